# dataforge recipe: R2R-CE with the sensor InternNav evaluates its VLN-CE models with, for
# `dataforge export --to internnav`.
#
#   dataforge build recipes/internnav.yaml && dataforge export build/internnav --to internnav exports/internnav
#
# Needs R2R-CE and the Matterport3D meshes on disk, as recipes/r2r_ce.yaml describes. The sensor and motion
# are scripts/eval/configs/vln_r2r.yaml of github.com/InternRobotics/InternNav (1a4287c): rgb and depth
# sensors 640 x 480, hfov 79, depth 0-10 m, forward_step_size 0.25, turn_angle 15. InternNav's LeRobot
# readers take a row, an rgb image and a depth image per primitive action: table frames with the monocular
# depth (depth.raw_mm). It reads no panorama. Every key left out has the default recipes/demo.yaml lists.

name: internnav
license: other                    # R2R-CE and MP3D are for research under their own terms

inputs:
  format: r2r_ce
  path: ../data/R2R_VLNCE_v1-3_preprocessed
  split: train
  scenes_root: ../data/scene_datasets

actions:
  forward_step_m: 0.25
  turn_step_deg: 15

camera:
  width: 640
  height: 480
  hfov_deg: 79
  sensor_height_m: 1.25

depth:
  dmin: 0.1
  dmax: 10.0
  raw_mm: true

panorama:
  enabled: false

tasks: [action]

output:
  frames_table: true
