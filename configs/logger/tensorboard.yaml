enabled: true
log_every: 10               # steps between scalar logs (every loss term, lr, images/s)
image_every: 200            # steps between image panels (keypoints + 3D box, mask, heatmaps, vector field)
num_images: 2               # images per panel
