%YAML 1.2
---
image_width: 648
image_height: 486
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 760., 0., 323.5, 0., 760., 242.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.17999999999999999, 0.12, 0., 0., 0. ]
