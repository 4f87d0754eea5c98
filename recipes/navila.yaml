# dataforge recipe: R2R-CE with the sensor NaVILA trains on, for `dataforge export --to navila`.
#
#   dataforge build recipes/navila.yaml && dataforge export build/navila --to navila exports/navila
#
# Needs R2R-CE and the Matterport3D meshes on disk, as recipes/r2r_ce.yaml describes. The sensor and motion
# are NaVILA's VLN-CE evaluation's: evaluation/habitat_extensions/config/vlnce_task.yaml of NaVILA (read in
# two forks of AnjieCheng/NaVILA that agree, D3fy-Crypto/NaVILA 42a221a and WGZ-W/Navila-W fd0f2ea): RGB_SENSOR
# 512 x 512, HFOV 90, FORWARD_STEP_SIZE 0.25, TURN_ANGLE 15 (its DEPTH_SENSOR is 256 x 256); answers merge up to
# 3 primitives ("move forward 75 cm"). NaVILA's agent keeps a frame after every primitive action as its
# history, so table frames is written and the export's history is those frames. It reads no panorama.
# Every key left out has the default recipes/demo.yaml lists.

name: navila
license: other                    # R2R-CE and MP3D are for research under their own terms

inputs:
  format: r2r_ce
  path: ../data/R2R_VLNCE_v1-3_preprocessed
  split: train
  scenes_root: ../data/scene_datasets

actions:
  forward_step_m: 0.25
  turn_step_deg: 15
  max_merge: 3

camera:
  width: 512
  height: 512
  hfov_deg: 90
  sensor_height_m: 1.25

panorama:
  enabled: false

tasks: [action]

output:
  frames_table: true
