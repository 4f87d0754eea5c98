# The method's depth study: depth format (colormapped RGB vs grey levels) x normalisation (linear, inverse,
# log). All six variants share one render of each pose; only the depth encoding differs.
#
#   dataforge ablate recipes/ablations/depth_format.yaml
base: ../demo.yaml
name: depth-format
output: ../../build/ablations/depth-format
grid:
  depth.colormap: [turbo, gray]
  depth.encoding: [linear, inverse, log]
