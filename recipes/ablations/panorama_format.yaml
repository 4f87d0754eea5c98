# The method's panorama-format study: one 360-degree equirectangular image vs four 90-degree cubemap faces,
# everything else identical (same episodes, steps and order).
#
#   dataforge ablate recipes/ablations/panorama_format.yaml
#
# The equirect's size follows the faces' (panorama.equirect_height: null = 2 x face_size, 448 x 896 for the
# base recipe's 224 px faces), so both formats resolve the same angle per pixel (180 / 448 = 90 / 224 degrees)
# and the study compares formats, not resolutions. Set panorama.equirect_height in the grid to study size too.
# Point `base` at your own recipe (e.g. ../r2r_ce.yaml) to run the study on real data.
base: ../demo.yaml                          # the base recipe, relative to this file
name: panorama-format                       # default: this file's name
output: ../../build/ablations/panorama-format   # variant <v> is built into <output>/<v>
grid:                                       # every combination of these dotted recipe keys
  panorama.format: [cubemap, equirect]
