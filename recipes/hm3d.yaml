# dataforge recipe: ScaleVLN-style augmented R2R-CE episodes on HM3D scenes (StreamVLN / NaVILA style data).
#
#   pip install 'dataforge[hm3d]'         # the KTX2 / Basis texture transcoder (and Draco, meshopt decoders)
#   dataforge build recipes/hm3d.yaml
#
# Needs the data on disk (not downloaded by dataforge):
#   data/datasets/scalevln/train/train.json.gz  episodes in VLN-CE's R2R format ({"episodes": [...]}) and
#       train_gt.json.gz beside it with each episode's logged actions and locations (a build replays them).
#       Files of hundreds of thousands of episodes are read as a stream.
#   data/scene_datasets/hm3d/{split}/{nnnnn}-{id}/{id}.basis.glb, HM3D's habitat-format scenes (Matterport's
#       HM3D licence). Their textures are KTX2 / Basis Universal (glTF KHR_texture_basisu).
# An episode's scene_id may be the Habitat path ("hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb", with or
# without "data/scene_datasets/"), the folder name ("00800-TEEsavR23oF") or the bare id ("TEEsavR23oF"): ids
# that are not a path below scenes_root are looked up among its folders (see dataforge.scenes.resolve_scene_path).
# Every key not listed takes the default that recipes/r2r_ce.yaml lists; the sensor is R2R-CE's.

name: hm3d_scalevln

inputs:
  format: r2r_ce                  # ScaleVLN's VLN-CE conversion keeps R2R-CE's layout
  path: ../data/datasets/scalevln # the folder holding train/train.json.gz
  split: train
  scenes_root: ../data/scene_datasets
  up_axis: z                      # HM3D scans are Z-up files, as MP3D's are; Habitat rotates them to Y-up
  limit: null
  episode_ids: null

actions:
  forward_step_m: 0.25
  turn_step_deg: 15

camera:
  hfov_deg: 90
  width: 224
  height: 224
  sensor_height_m: 1.25

panorama:
  enabled: true
  format: cubemap
  face_size: 224

output:
  dir: ../build/hm3d_scalevln
  shard_bytes: 256MB

workers: 2
on_error: skip                    # augmented data holds some episodes that fail (a scene not downloaded, ...):
                                  #   they are listed in meta/info.json instead of stopping the build
