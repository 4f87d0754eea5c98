# dataforge recipe: closed-loop (DAgger) rollouts in the embedded demo house, nothing to download:
#
#   dataforge rollout recipes/demo_dagger.yaml                          # the expert alone (round 0: beta = 1)
#   dataforge rollout recipes/demo_dagger.yaml --policy random --round 2
#   dataforge rollout recipes/demo_dagger.yaml --policy mypkg.nav:make_policy --round 1
#
# Every other key is as in recipes/demo.yaml (which lists them all); docs/dagger.md explains the loop.

name: demo_dagger
inputs:
  format: synthetic
  synthetic:
    episodes: 8
camera: {width: 128, height: 128}
panorama: {face_size: 128}
dagger:
  policy: expert                  # what drives, with the expert (p^round of the decisions)
  round: 0
  p: 0.9
  labels: expert                  # each pose labelled with the expert's next actions (classic DAgger)
  intervene_after: 12
  stop_far_m: 3.0
