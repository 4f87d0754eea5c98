# dataforge recipe: the embedded procedural demo house. Nothing to download:
#
#   dataforge build recipes/demo.yaml
#
# Every key is listed with its default value, so this file doubles as the reference for the recipe format.
# Leave a key out to get its default. Relative paths are relative to this file's folder (recipes/); "~" works.

name: demo                        # dataset name; default: this file's name without .yaml
license: unknown                  # Hugging Face licence id for the card; default unknown

inputs:
  format: synthetic               # required: r2r_ce | rxr_ce | jsonl | synthetic | "package.module:function"
  # path: ../data/...             # episodes file or folder; required except for synthetic
  split: demo                     # split name; default "demo" for synthetic, "val_seen" otherwise; the
                                  #   rows' split and the Hugging Face split (synthetic: any name, e.g. train)
  # splits: [train, val_seen]     # several splits in one build, each a Hugging Face split (split is then
                                  #   not read); limit counts per split; default none
  # role: guide                   # rxr_ce only: guide | follower | [guide, follower] | "*" (both); default guide
  # languages: [en-US, en-IN, hi-IN, te-IN]  # rxr_ce only: instruction languages to keep; default all four
  # scenes_root: ../data/scene_datasets      # folder the episodes' scene_id paths are relative to; default none
  up_axis: y                      # y | z: the scene meshes' up axis; default z for r2r_ce/rxr_ce (MP3D is
                                  #   Z-up), for synthetic the synthetic.up_axis below, y otherwise
  limit: null                     # integer >= 1: build only the first N episodes; null = all
  episode_ids: null               # list of episode ids to keep (integers or strings); null = all
  extra_columns: []               # episode fields carried as columns of every row (null where an episode lacks
                                  #   one): role, language, instruction_id, annotator_id, edit_distance,
                                  #   timed_instruction, instruction_tokens (the two lists repeat in each row),
                                  #   geodesic_distance; r2r_ce/synthetic have only the last two; default none,
                                  #   rxr_ce [role, language, instruction_id, annotator_id, edit_distance]
  max_instruction_chars: 50000    # size caps of the built-in readers, checked as a file is read (a .gz counts
                                  #   inflated), each refusal one line naming the file and the field: characters
                                  #   of one instruction, 1..10^8; default 50000
  max_episode_bytes: 16MB         # JSON text of one episode (a record, a ground-truth entry, a JSONL line),
                                  #   1kB..10GB; default 16MB
  max_episode_file_bytes: 16GB    # one episode or ground-truth file, inflated, 1kB..100TB; default 16GB
  max_episode_actions: 20000      # primitive actions (or JSONL poses) of one episode, 2..10^7; default 20000
  synthetic:                      # synthetic only
    seed: 0                       # integer 0..2^32-1: random seed of the house and its trajectories; default 0
    episodes: 24                  # integer 1..100000: number of episodes; default 24
    up_axis: y                    # y | z: axis the house mesh is generated with; default y

actions:
  forward_step_m: 0.25            # metres per FORWARD primitive, > 0; default 0.25
  turn_step_deg: 15               # degrees per LEFT/RIGHT primitive, in (0, 180]; default 15 (30 for rxr_ce)
  tilt_step_deg: null             # degrees per LOOK_UP/LOOK_DOWN primitive (ids 4, 5), in (0, 90]: the camera
                                  #   pitches, the body stays; default 30 for rxr_ce, none otherwise (r2r_ce and
                                  #   synthetic have no looks; jsonl refuses them without it)
  max_merge: 3                    # integer 1..100: at most this many equal primitives merge into one step
  wording:                        # text of a merged step; {amount} is centimetres (forward) or degrees (turns)
    forward: "move forward {amount} cm"
    left: "turn left {amount} degrees"
    right: "turn right {amount} degrees"
    look_up: "look up {amount} degrees"      # {amount}: degrees of LOOK_UP, merged as turns are
    look_down: "look down {amount} degrees"
    stop: "stop"                  # no placeholder

renderer:
  name: raycast                   # renderer backend (built in: raycast, pybullet, gl, warp); default raycast
  settings: {}                    # free-form keyword arguments for the backend; default none. raycast:
                                  #   threads (1), texture_lod (true: mipmapped textures, as habitat-sim),
                                  #   supersample (1: one ray per pixel; k: k x k, RGB box-filtered);
                                  #   pybullet: near, far, double_sided, supersample; gl: near, far,
                                  #   cull_back_faces, occlusion_culling, threads, chunk_faces, supersample;
                                  #   warp: device (cuda | cuda:N | cpu; default cuda), texture_lod, supersample

camera:                           # the monocular agent camera
  hfov_deg: 90                    # horizontal field of view, degrees, 0 < x < 180; default 90
  width: 224                      # pixels, 8..4096; default 224
  height: 224                     # pixels, 8..4096; default 224
  sensor_height_m: 1.25           # camera height above the agent's base, metres, > 0; default 1.25
  pitch_deg: 0                    # camera pitch, degrees, positive up, -90..90 (e.g. -30 for a look-down
                                  #   camera); the agent's looks add to it; the panorama stays level; default 0
  refuse_inside_geometry: true    # refuse an episode with a camera inside the scene's meshes or under its
                                  #   floors (one line naming the step; skipped under on_error: skip); false
                                  #   renders such poses as they are; default true

history:
  frames: 8                       # integer 0..64: past frames per sample, spread evenly over the path so far
  policy: pad                     # pad | repeat: with fewer past steps than frames, list each once (pad)
                                  #   or repeat some to always give `frames`; default pad
  storage: embed                  # embed | reference: history images inside each row, or only the indices
                                  #   of earlier rows; default embed
  source: merged                  # merged | primitive: the observations history frames are spread over: the
                                  #   merged steps', or the frame after every primitive action (25 cm /
                                  #   15 degrees; the seed method's "full sequence of past observations");
                                  #   default merged (render cost: docs/scale.md)

future_actions: 3                 # integer 1..100: future merged actions each sample predicts; default 3
step_rows: merged                 # merged | primitive: a step row at every merged step, or at every frame
                                  #   (labels: the next K merged actions from that pose; frame_index and
                                  #   at_merged_step tell which); default merged

panorama:
  enabled: true                   # render a panorama per step; default true
  format: cubemap                 # cubemap | equirect; default cubemap
  face_size: 224                  # cubemap face edge, pixels, 8..4096; default 224
  equirect_height: null           # equirect height, pixels, 8..4096 (width is twice this); default null =
                                  #   ceil(pi x face_size), at most 4096 (704 x 1408 for 224 px faces):
                                  #   180 / height degrees per pixel, as fine as the faces' finest on the
                                  #   horizon (57.3 / face_size at their edges; 115 / face_size at centres)

depth:
  encoding: log                   # linear | inverse | log: how metres map to colour levels; default log
  dmin: 0.1                       # metres, > 0 and < dmax; default 0.1
  dmax: 10.0                      # metres; default 10.0
  colormap: turbo                 # turbo | jet | gray; default turbo
  raw_mm: false                   # also store lossless 16-bit depth in millimetres (the panorama's, and the
                                  #   monocular camera's in table frames); default false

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
  rollouts: 2                     # integer 1..100: rollouts per episode; default 2
  seed: 0                         # integer 0..2^32-1: with the episode id and rollout index, seeds each rollout
  max_steps: 500                  # primitives a rollout may take, 1..10000; one that has not stopped by then is dropped
  max_burst: 2                    # longest deviation, in primitive steps, 1..100; default 2
  stop_radius_m: 0.5              # the oracle stops within this distance of the goal, metres; default 0.5
  agent:                          # the agent's cylinder for collision checks against the scene mesh; also
                                  #   the body that walks episodes given as actions alone over the floor
                                  #   and whose knees the inside-geometry check of cameras uses
                                  #   (docs/navigation.md), with or without recovery
    radius_m: 0.1                 # metres; default 0.1 (0.18 for rxr_ce)
    height_m: 1.5                 # metres; default 1.5 (0.88 for rxr_ce)
    max_climb_m: 0.2              # the largest step up or down it takes, metres, < height_m; default 0.2
    slide: true                   # a blocked forward step slides along the obstacle or stays (Habitat's
                                  #   ALLOW_SLIDING); default true, false for rxr_ce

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
  dir: ../build/demo              # output folder, or an object store prefix (s3://bucket/prefix); default
                                  #   build/<name> beside the recipe
  storage_options: {}             # s3:// only: pyarrow.fs.S3FileSystem keywords (endpoint_override, region,
                                  #   ...); default {}: the AWS_* environment variables
  shard_bytes: 256MB              # target Parquet shard size: bytes or "256MB", "1GiB" (MB = 10^6), at most 10GB; default 256MB
  row_group_bytes: 4MB            # Parquet row group size: small, for shuffled reads; at most 10GB; default 4MB
  frames_table: null              # true | false | null: write table frames (data/frames: one row per
                                  #   frame, its pose, primitive action and RGB); null = when history.source
                                  #   or step_rows is primitive

workers: auto                     # auto | integer >= 1: parallel worker processes; default auto, one per core
                                  #   this process may use (os.sched_getaffinity); a build of fewer shards
                                  #   than workers has them share its shards' episodes (same bytes)
executor: local                   # local | ray; default local
on_error: stop                    # stop | skip: on a bad episode, stop the build or skip the episode
progress: true                    # show progress bars; default true
