# dataforge recipe: R2R-CE with the sensor StreamVLN trains on, for `dataforge export --to streamvln`.
#
#   dataforge build recipes/streamvln.yaml && dataforge export build/streamvln --to streamvln exports/streamvln
#
# Needs R2R-CE and the Matterport3D meshes on disk, as recipes/r2r_ce.yaml describes. The sensor and motion
# are StreamVLN's: config/vln_r2r.yaml of github.com/InternRobotics/StreamVLN (0796d50): rgb_sensor 640 x 480,
# hfov 79, forward_step_size 0.25, turn_angle 15; the camera height is habitat-lab's default sensor position
# (1.25 m), which that config keeps. StreamVLN's VLNActionDataset reads a frame after every primitive action,
# so table frames is written; it reads no panorama. Every key left out has the default recipes/demo.yaml lists.

name: streamvln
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

panorama:
  enabled: false

tasks: [action]

output:
  frames_table: true
