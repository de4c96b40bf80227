enabled: false
log_every: 10
image_every: 0
num_images: 0
