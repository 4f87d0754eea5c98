# The method's panorama-format study: one 360-degree equirectangular image vs four 90-degree cubemap faces,
# everything else identical (same episodes, steps and order).
#
#   dataforge ablate recipes/ablations/panorama_format.yaml
#
# The equirect's size follows the faces' (panorama.equirect_height: null = ceil(pi x face_size), 704 x 1408
# for the base recipe's 224 px faces): its 180 / 704 = 0.256 degrees per pixel are as fine as the faces' finest
# on the horizon (57.3 / 224 degrees at their edges), so projected back onto the faces it matches them (within
# 10/255 on 98% of the demo house's pixels; 2 x face_size, the faces' mean angle per pixel: 95%) and the study
# compares formats, not resolutions. Set panorama.equirect_height in the grid to study size too.
# Point `base` at your own recipe (e.g. ../r2r_ce.yaml) to run the study on real data.
base: ../demo.yaml                          # the base recipe, relative to this file
name: panorama-format                       # default: this file's name
output: ../../build/ablations/panorama-format   # variant <v> is built into <output>/<v>
grid:                                       # every combination of these dotted recipe keys
  panorama.format: [cubemap, equirect]
