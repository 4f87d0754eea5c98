# dataforge recipe: R2R-CE (VLN-CE, Krantz et al. 2020) on Matterport3D scenes.
#
#   dataforge build recipes/r2r_ce.yaml
#
# Needs the data on disk (not downloaded by dataforge), laid out as VLN-CE expects:
#   data/R2R_VLNCE_v1-3_preprocessed/{split}/{split}.json.gz (+ {split}_gt.json.gz), from the VLN-CE repo
#   data/scene_datasets/mp3d/{scan}/{scan}.glb, Matterport3D habitat meshes (needs the MP3D licence)
# Sensor and motion settings are VLN-CE's R2R ones: habitat_extensions/config/vlnce_task.yaml of
# github.com/jacobkrantz/VLN-CE, over habitat-lab v0.1.7's habitat/config/default.py for what it leaves out.
# Every key is listed; leave one out to get the default shown.
# Relative paths are relative to this file's folder (recipes/); "~" works.

name: r2r_ce                      # dataset name; default: this file's name without .yaml
license: other                    # Hugging Face licence id for the card (R2R-CE, RxR-CE, MP3D: research
                                  #   terms); default unknown

inputs:
  format: r2r_ce                  # required: r2r_ce | rxr_ce | jsonl | synthetic | "package.module:function"
  path: ../data/R2R_VLNCE_v1-3_preprocessed  # episodes: a {split}.json.gz file or the folder holding
                                  #   {split}/{split}.json.gz; required except for synthetic
  split: val_seen                 # train | val_seen | val_unseen | ...; default val_seen
  # splits: [train, val_seen]     # several splits in one build, each a Hugging Face split (split is then
                                  #   not read); limit counts per split; default none
  # role / languages: rxr_ce only
  extra_columns: []               # episode fields carried as columns of every row: instruction_tokens
                                  #   (VLN-CE's token ids, 200 a row, repeated in each step row),
                                  #   geodesic_distance (info.geodesic_distance); default none
  scenes_root: ../data/scene_datasets  # folder the episodes' scene_id (mp3d/<scan>/<scan>.glb) is relative to
  up_axis: z                      # y | z: the scene meshes' up axis; default z for r2r_ce/rxr_ce (MP3D is Z-up)
  limit: null                     # integer >= 1: build only the first N episodes; null = all
  episode_ids: null               # list of episode ids to keep (integers or strings); null = all
  # max_instruction_chars / max_episode_bytes / max_episode_file_bytes / max_episode_actions: size caps
                                  #   (50000, 16MB, 16GB inflated, 20000); see demo.yaml
  # synthetic: synthetic only

actions:
  forward_step_m: 0.25            # metres per FORWARD primitive, > 0; default 0.25 (FORWARD_STEP_SIZE: 0.25)
  turn_step_deg: 15               # degrees per LEFT/RIGHT primitive, in (0, 180]; default 15 (TURN_ANGLE: 15)
  # tilt_step_deg: none: R2R-CE has no LOOK_UP/LOOK_DOWN (POSSIBLE_ACTIONS: [STOP, MOVE_FORWARD, TURN_LEFT,
  #   TURN_RIGHT]); an action 4 or 5 in its ground truth is refused
  max_merge: 3                    # integer >= 1: at most this many equal primitives merge into one step
  wording:                        # text of a merged step; {amount} is centimetres (forward) or degrees (turns)
    forward: "move forward {amount} cm"
    left: "turn left {amount} degrees"
    right: "turn right {amount} degrees"
    look_up: "look up {amount} degrees"      # {amount}: degrees of LOOK_UP, merged as turns are
    look_down: "look down {amount} degrees"
    stop: "stop"                  # no placeholder

renderer:
  name: raycast                   # renderer backend (built in: raycast, pybullet, gl); default raycast
  settings: {}                    # free-form keyword arguments for the backend; default none. raycast:
                                  #   threads (1), texture_lod (true: mipmapped textures, as habitat-sim),
                                  #   supersample (1: one ray per pixel; k: k x k, RGB box-filtered);
                                  #   pybullet: near, far, double_sided, supersample; gl: near, far,
                                  #   cull_back_faces, occlusion_culling, threads, chunk_faces, supersample

camera:                           # the monocular agent camera
  hfov_deg: 90                    # horizontal field of view, degrees, 0 < x < 180; default 90 (RGB_SENSOR.HFOV)
  width: 224                      # pixels, >= 8; default 224 (RGB_SENSOR.WIDTH; its DEPTH_SENSOR is 256x256)
  height: 224                     # pixels, >= 8; default 224
  sensor_height_m: 1.25           # camera height above the agent's base, metres, > 0; default 1.25
                                  #   (habitat-lab's SIMULATOR_SENSOR.POSITION [0, 1.25, 0])
  pitch_deg: 0                    # camera pitch, degrees, positive up, -90..90; the panorama stays level
  refuse_inside_geometry: true    # refuse an episode with a camera inside a mesh or under the floor (MP3D meshes
                                  #   are untried here: set false if real poses are refused); default true

history:
  frames: 8                       # integer >= 0: past frames per sample, spread evenly over the path so far
  policy: pad                     # pad | repeat: with fewer past steps than frames, list each once (pad)
                                  #   or repeat some to always give `frames`; default pad
  storage: embed                  # embed | reference: history images inside each row, or only the indices
                                  #   of earlier rows; default embed
  source: merged                  # merged | primitive: the observations history frames are spread over: the
                                  #   merged steps', or the frame after every primitive action (25 cm /
                                  #   15 degrees; the seed method's "full sequence of past observations");
                                  #   default merged (render cost: docs/scale.md)

future_actions: 3                 # integer >= 1: future merged actions each sample predicts; default 3
step_rows: merged                 # merged | primitive: a step row at every merged step, or at every frame
                                  #   (labels: the next K merged actions from that pose; frame_index and
                                  #   at_merged_step tell which); default merged

panorama:
  enabled: true                   # render a panorama per step; default true
  format: cubemap                 # cubemap | equirect; default cubemap
  face_size: 224                  # cubemap face edge, pixels, >= 8; default 224
  equirect_height: null           # equirect height, pixels, >= 8 (width is twice this); default null =
                                  #   ceil(pi x face_size), at most 4096 (704 x 1408 for 224 px faces):
                                  #   180 / height degrees per pixel, as fine as the faces' finest on the
                                  #   horizon (57.3 / face_size at their edges; 115 / face_size at centres)

depth:
  encoding: log                   # linear | inverse | log: how metres map to colour levels; default log
  dmin: 0.1                       # metres, > 0 and < dmax; default 0.1
  dmax: 10.0                      # metres; default 10.0
  colormap: turbo                 # turbo | jet | gray; default turbo
  raw_mm: false                   # also store lossless 16-bit depth in millimetres; default false

images:
  codec: jpeg                     # jpeg | png | webp for RGB images; default jpeg
  quality: 90                     # 1..100, for lossy codecs; default 90
  depth_codec: png                # jpeg | png | webp for depth colour images; default png (lossless, so
                                  #   they decode back to metres)

tasks:                            # samples to produce; default all (without pano_* when panorama is off)
  - action
  - pano_rgb
  - pano_depth
  - next_pano_rgb
  - next_pano_depth
  - instruction_reasoning

prompts:
  with_instruction: both          # both | with | without: prompt variants with/without the instruction
  conversations: false            # also a column per task and variant in the LLaVA form, conversations_<task>
                                  #   (_no_instruction for the variant without): [{from: human, value: prompt},
                                  #   {from: gpt, value: answer}]; default false
  image_token: "<image>"          # the token that marks each image in a prompt (and an image answer)
  # Templates (str.format, named placeholders; an unknown one is refused when the recipe loads). Per-step
  # tasks: {history} (the history sentence below, empty without history frames) or {history_images} (the
  # tokens alone), {current_image}, {instruction}, {K} (future_actions), {panorama_words}; each image
  # placeholder exactly once. Answers: {answer} (the actions in words; an image token per target image; the
  # instruction), {K}, {panorama_words}. The defaults follow; recipes/monodream.yaml puts the history first.
  history: "These are {num_history} frames from your past observations: {history_images}. "
  action:
    template: 'You are a navigation agent in an indoor environment. Your instruction is: "{instruction}" {history}This is your current view: {current_image}. What are your next {K} actions?'
    answer: "{answer}"
  pano_rgb:
    template: 'You are a navigation agent in an indoor environment. Your instruction is: "{instruction}" {history}This is your current view: {current_image}. Imagine the panorama around you now: {panorama_words}.'
    without_instruction: "You are a navigation agent in an indoor environment. {history}This is your current view: {current_image}. Imagine the panorama around you now: {panorama_words}."
    answer: "{answer}"
  pano_depth:
    template: 'You are a navigation agent in an indoor environment. Your instruction is: "{instruction}" {history}This is your current view: {current_image}. Imagine the depth of the panorama around you now: {panorama_words}.'
    without_instruction: "You are a navigation agent in an indoor environment. {history}This is your current view: {current_image}. Imagine the depth of the panorama around you now: {panorama_words}."
    answer: "{answer}"
  next_pano_rgb:
    template: 'You are a navigation agent in an indoor environment. Your instruction is: "{instruction}" {history}This is your current view: {current_image}. Imagine the panorama around you after your next action: {panorama_words}.'
    without_instruction: "You are a navigation agent in an indoor environment. {history}This is your current view: {current_image}. Imagine the panorama around you after your next action: {panorama_words}."
    answer: "{answer}"
  next_pano_depth:
    template: 'You are a navigation agent in an indoor environment. Your instruction is: "{instruction}" {history}This is your current view: {current_image}. Imagine the depth of the panorama around you after your next action: {panorama_words}.'
    without_instruction: "You are a navigation agent in an indoor environment. {history}This is your current view: {current_image}. Imagine the depth of the panorama around you after your next action: {panorama_words}."
    answer: "{answer}"
  instruction_reasoning:          # placeholders {frame_images}, {num_frames}; answer: {answer} (the instruction)
    template: "You are a navigation agent in an indoor environment. These {num_frames} frames show the path you walked, in order: {frame_images}. What instruction were you following?"
    answer: "{answer}"

recovery:                         # DAgger-style recovery data: perturbed rollouts labelled by an oracle
  enabled: false                  # also make recovery rollouts of every episode; default false
  keep_oracle: true               # keep the episodes' own (oracle) rows next to their rollouts; default true
  beta: 0.2                       # probability per step of starting a deviation, 0..1; default 0.2
  deviations: [wrong_turn, skipped_turn, extra_forward]   # the kinds of deviation to draw from; default all
  rollouts: 2                     # integer >= 1: rollouts per episode; default 2
  seed: 0                         # integer >= 0: with the episode id and rollout index, seeds each rollout
  max_steps: 500                  # primitives a rollout may take; one that has not stopped by then is dropped
                                  #   (ENVIRONMENT.MAX_EPISODE_STEPS: 500)
  max_burst: 2                    # longest deviation, in primitive steps; default 2
  stop_radius_m: 0.5              # the oracle stops within this distance of the goal, metres; default 0.5
                                  #   (VLN-CE's oracle GOAL_RADIUS, habitat_extensions/config/default.py)
  agent:                          # the agent's cylinder for collision checks against the scene mesh
    radius_m: 0.1                 # metres; default 0.1 (habitat-lab's AGENT_0.RADIUS; 0.18 for rxr_ce)
    height_m: 1.5                 # metres; default 1.5 (habitat-lab's AGENT_0.HEIGHT; 0.88 for rxr_ce)
    max_climb_m: 0.2              # the largest step up or down it takes, metres, < height_m; default 0.2
    slide: true                   # a blocked forward step slides along the obstacle or stays; default true
                                  #   (HABITAT_SIM_V0.ALLOW_SLIDING: True)

dagger:                           # closed-loop rollouts: a policy in the loop with the expert (docs/dagger.md)
  policy: null                    # the policy: expert | random | perturbed | replay | an entry point of
                                  #   dataforge.policies | "package.module:factory"; null = no rollouts.
                                  #   `dataforge rollout` (--policy) runs it; so does build when it is set
  policy_settings: {}             # keyword arguments of the factory, factory(worker_index, device, **these):
                                  #   random {seed, stop_probability}, perturbed {seed, beta, deviations,
                                  #   max_burst}, replay {path: a JSONL file of {episode_id, actions}}
  device: cpu                     # the device string given to the factory (cuda, cuda:1, ...); default cpu
  round: 0                        # DAgger round, integer >= 0 (--round); default 0
  p: 0.9                          # the expert acts at a decision with probability beta = p^round (StreamVLN's
                                  #   dagger_p: round 0 is the expert alone); p = 0: the policy alone; default 0.9
  seed: 0                         # integer 0..2^32-1: with the episode id and round, seeds the beta draws
  expert_actions: 1               # primitives the expert takes per draw, 1..100 (StreamVLN: 4); default 1
  intervene_after: 12             # policy actions in a row unlike the expert's after which the expert takes
                                  #   over, >= 1; null = never; default 12
  takeover_steps: 10              # primitives the expert drives when it takes over, 1..10000; default 10
  stop_far_m: 3.0                 # a policy STOP this far or farther from the goal hands over to the expert
                                  #   (not taken), metres; null = the rollout ends there; default 3.0
  max_steps: 500                  # actions a rollout may take, STOP included, 1..10000; default 500
  labels: expert                  # expert | executed: each pose labelled with the expert's next actions
                                  #   (classic DAgger) or with the actions taken (StreamVLN); default expert
  keep_within_m: null             # keep a rollout only if it ends nearer the goal than this, metres (StreamVLN:
                                  #   0.5); null = no filter; every rollout has its row in table rollouts
  max_path_ratio: null            # keep a rollout only if its path is at most this times the reference's
                                  #   length; null = no filter; default null
  keep_oracle: false              # also the episodes' own (oracle) rows; default false
  success_distance_m: 3.0         # success and nDTW's threshold, metres (VLN-CE's SUCCESS_DISTANCE); default 3.0
  stop_radius_m: 0.5              # the expert stops within this distance of the goal, metres; default 0.5
  agent:                          # the body that moves (as recovery.agent)
    radius_m: 0.1                 # metres; default 0.1 (0.18 for rxr_ce)
    height_m: 1.5                 # metres; default 1.5 (0.88 for rxr_ce)
    max_climb_m: 0.2              # metres, < height_m; default 0.2
    slide: true                   # slide along what blocks a forward step; default true, false for rxr_ce
  batch_size: 8                   # episodes of a shard a worker runs at once (one policy call for all); default 8
  policy_timeout_s: 300           # a reset or act call that takes longer fails the build, seconds; default 300
  num_gpus: 0                     # GPUs each Ray task asks for (executor: ray), so a GPU policy gets one; default 0

rebalance:                        # action rebalancing of the step rows (NaVILA duplicates samples of rare actions)
  by: none                        # none | first_action | merged_action: the class of a row is the kind of its
                                  #   first future action (forward, left, right, stop, ...) or that whole merged
                                  #   action ("forward 75", "left 45", "stop"); none = off; default none
  target: uniform                 # uniform, or a weight per class, e.g. {forward: 3.5, left: 2, right: 2,
                                  #   stop: 1.5} (NaVid's ratio); a class it leaves out keeps its rows
  method: duplicate               # duplicate | subsample: grow the other classes to the largest's share, or draw
                                  #   them down to the smallest's; duplicates refer to their row's images (an
                                  #   index, meta/balance.parquet; dataforge.open(DIR, balanced=True)); default duplicate
  seed: 0                         # integer 0..2^32-1: which rows are drawn; default 0

output:
  dir: ../build/r2r_ce            # output folder, or an object store prefix (s3://bucket/prefix); default
                                  #   build/<name> beside the recipe
  storage_options: {}             # s3:// only: pyarrow.fs.S3FileSystem keywords (endpoint_override, region,
                                  #   ...); default {}: the AWS_* environment variables
  shard_bytes: 256MB              # target Parquet shard size: bytes or "256MB", "1GiB" (MB = 10^6); default 256MB
  row_group_bytes: 4MB            # Parquet row group size: small, for shuffled reads; default 4MB
  frames_table: null              # true | false | null: write table frames (data/frames: one row per
                                  #   frame, its pose, primitive action and RGB); null = when history.source
                                  #   or step_rows is primitive

workers: auto                     # auto | integer >= 1: parallel worker processes; default auto, one per core
                                  #   this process may use (os.sched_getaffinity); a build of fewer shards
                                  #   than workers has them share its shards' episodes (same bytes)
executor: local                   # local | ray; default local
on_error: stop                    # stop | skip: on a bad episode, stop the build or skip the episode
progress: true                    # show progress bars; default true
