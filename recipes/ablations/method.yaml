# The five variants compared in the method's appendix, built in one run: three depth normalisations on the
# cubemap, log depth on an equirect, and log depth with a second colormap. The four cubemap variants share
# one render; the equirect variant casts its own rays, at the default size that follows the faces
# (panorama.equirect_height: null = ceil(pi x face_size): 704 x 1408 for 224 px faces, as fine as the faces'
# finest pixels on the horizon).
#
#   dataforge ablate recipes/ablations/method.yaml
base: ../demo.yaml
name: method
output: ../../build/ablations/method
variants:
  - {name: cubemap-linear, set: {panorama.format: cubemap, depth.encoding: linear}}
  - {name: cubemap-inverse, set: {panorama.format: cubemap, depth.encoding: inverse}}
  - {name: cubemap-log, set: {panorama.format: cubemap, depth.encoding: log}}
  - {name: equirect-log, set: {panorama.format: equirect, depth.encoding: log}}
  - {name: cubemap-log-jet, set: {panorama.format: cubemap, depth.encoding: log, depth.colormap: jet}}
