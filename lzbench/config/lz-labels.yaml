# Label map of the LZDM paper's released data (SemanticKITTI conventions). On-disk ids reuse
# SemanticKITTI's "parking" (44) and "vegetation" (70); lzbench's internal ids are 0/1/2.
name: "lzdm-landing-zones"
labels:
  0: "unlabeled"
  44: "LZ"
  70: "Non-LZ"
# bgr, as in semantic-kitti-api. The one colour scheme of lzbench's figures (report, sites) and
# coloured exports: LZ blue, non-LZ red, unlabelled mid grey (black is kept for "no points").
color_map:
  0: [128, 128, 128]
  44: [242, 102, 33]
  70: [26, 31, 230]
content:  # Holyrood-Paradise class frequencies, from the paper's data config
  0: 0.0003
  44: 0.4489
  70: 0.5508
learning_map:
  0: 0
  44: 1
  70: 2
learning_map_inv:
  0: 0
  1: 44
  2: 70
learning_ignore:
  0: true
  1: false
  2: false
