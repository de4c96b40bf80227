# hvnet import-labels: photos of a real object + clicked 2D points of its known 3D keypoints → a BOP
# dataset (one PnP pose per photo, rendered masks, overlays) that check-dataset, train and eval read.
#   hvnet import-labels images=photos/ points=clicks.json mesh=obj.ply camera=camera.json out_dir=data/mine
#   hvnet import-labels ... points=labelme_dir/ keypoints_3d=keypoints.json     # labelme (point labels = indices)
#   hvnet import-labels ... points=annotations.xml keypoints_3d=keypoints.json  # a CVAT for images XML export
#   hvnet train data=bop data.root=data/mine data.split=train data.obj_id=1 ...
# points: {"keypoints_3d": [[x, y, z], ...] (mm, model frame), "images": {"name.png": [[u, v] or null, ...]}}.
# The one place for these defaults: hvnet.data.labels.ImportLabelsConfig mirrors this file key for key.
images: null                  # folder of the photos (names as in the points file)
points: null                  # hvnet JSON, a labelme JSON file or folder, or a CVAT XML export
mesh: null                    # the object's mesh (.ply .obj .stl .glb .gltf), model frame (the frame of keypoints_3d)
units: mm                     # the mesh's length unit: mm | cm | m | inch (keypoints_3d are mm)
camera: null                  # hvnet infer --camera's file: JSON (K | cam_K | fx.. | cameraMatrix + distCoeffs),
                              # OpenCV FileStorage YAML/XML or ROS camera_info YAML; distortion is undone
out_dir: null                 # new or empty, or an earlier import of the same mesh (new images appended)
keypoints_3d: null            # labelme / CVAT: JSON list of [x, y, z] mm (index = the points' label)
obj_id: 1
split: train
scene_id: 0
max_reproj_px: 4.0            # a pose whose mean inlier reprojection error is larger is refused
ransac_threshold_px: 8.0      # RANSAC inlier threshold (six clicks or more; fewer: all are used)
min_inlier_fraction: 0.6      # fewer clicks agreeing with the pose than this fraction: refused
distance_mm: [10.0, 100000.0] # a pose whose object distance is outside [near, far] is refused
render_backend: auto          # auto | egl | numpy (the masks)
overlays: true                # overlays/IM_ID.png: the pose drawn on each imported photo

hydra:
  run:
    dir: outputs/import_labels/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/import_labels/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: import-labels
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
