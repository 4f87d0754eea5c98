# dataforge recipe: the seed method's training data (MonoDream-style monocular VLN with panoramic "dreaming")
# on R2R-CE.
#
#   dataforge build recipes/monodream.yaml
#
# Needs R2R-CE and the Matterport3D meshes on disk, as recipes/r2r_ce.yaml describes. What this recipe sets:
#   - the R2R-CE sensor: 224 x 224, HFOV 90, 1.25 m above the base; 25 cm / 15 degree primitives;
#   - N = 8 history frames spread uniformly over the full sequence of past observations: the frame after
#     every primitive action (history.source: primitive), so table frames is written too;
#   - K = 3 future merged actions per sample, a sample at every merged step;
#   - the panorama tasks (RGB and log-encoded depth, now and after the next action) and instruction
#     reasoning, beside action prediction;
#   - prompts in the seed method's order: the history video first, then the current view, then the
#     instruction, then the task's question; a LLaVA conversation column per task.
# Every key left out has the default that recipes/demo.yaml lists. Relative paths are relative to this file.

name: monodream
license: other                    # R2R-CE and MP3D are for research under their own terms

inputs:
  format: r2r_ce
  path: ../data/R2R_VLNCE_v1-3_preprocessed
  split: train
  scenes_root: ../data/scene_datasets
  extra_columns: [instruction_tokens, geodesic_distance]

actions:
  forward_step_m: 0.25            # VLN-CE R2R: FORWARD_STEP_SIZE 0.25
  turn_step_deg: 15               # TURN_ANGLE 15
  max_merge: 3

camera:                           # VLN-CE R2R RGB sensor
  hfov_deg: 90
  width: 224
  height: 224
  sensor_height_m: 1.25

history:
  frames: 8                       # N
  policy: pad
  storage: embed
  source: primitive               # "N frames uniformly from the full sequence of past observations"

future_actions: 3                 # K
step_rows: merged

panorama:
  enabled: true
  format: cubemap
  face_size: 224

depth:
  encoding: log
  dmin: 0.1
  dmax: 10.0

tasks: [action, pano_rgb, pano_depth, next_pano_rgb, next_pano_depth, instruction_reasoning]

prompts:
  with_instruction: both
  conversations: true
  image_token: "<image>"
  history: "Here is the video of what you have seen on the way so far, oldest first: {history_images}. "
  action:
    template: '{history}Here is what you see now: {current_image}. You are a robot finding your way through a house, and your instruction is: "{instruction}". Which {K} actions do you take next?'
    answer: "{answer}"
  pano_rgb:
    template: '{history}Here is what you see now: {current_image}. You are a robot finding your way through a house, and your instruction is: "{instruction}". Picture the whole view around you from where you stand: {panorama_words}.'
    without_instruction: "{history}Here is what you see now: {current_image}. You are a robot finding your way through a house. Picture the whole view around you from where you stand: {panorama_words}."
    answer: "{answer}"
  pano_depth:
    template: '{history}Here is what you see now: {current_image}. You are a robot finding your way through a house, and your instruction is: "{instruction}". Picture how far away things are all around you: {panorama_words}.'
    without_instruction: "{history}Here is what you see now: {current_image}. You are a robot finding your way through a house. Picture how far away things are all around you: {panorama_words}."
    answer: "{answer}"
  next_pano_rgb:
    template: '{history}Here is what you see now: {current_image}. You are a robot finding your way through a house, and your instruction is: "{instruction}". Picture the whole view around you once you have taken your next action: {panorama_words}.'
    without_instruction: "{history}Here is what you see now: {current_image}. You are a robot finding your way through a house. Picture the whole view around you once you have taken your next action: {panorama_words}."
    answer: "{answer}"
  next_pano_depth:
    template: '{history}Here is what you see now: {current_image}. You are a robot finding your way through a house, and your instruction is: "{instruction}". Picture how far away things will be all around you once you have taken your next action: {panorama_words}.'
    without_instruction: "{history}Here is what you see now: {current_image}. You are a robot finding your way through a house. Picture how far away things will be all around you once you have taken your next action: {panorama_words}."
    answer: "{answer}"
  instruction_reasoning:
    template: "You are a robot that has walked through a house. Here are {num_frames} views along your way, in order: {frame_images}. What instruction were you given?"
    answer: "{answer}"

output:
  dir: ../build/monodream
