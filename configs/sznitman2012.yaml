# Learning the LAPA tool model (Sznitman et al. 2012 data; the file is named after that paper) as in
# the RPMM paper's Table 1 (sec. 5.2): rotations every 5 degrees within 270-360 degrees, no flips,
# regularised and multiresolution features; the rest defaults.
rotation_range_deg: [270, 360]
rotation_step_deg: 5
flip: false
regularisation: intent
multiresolution: true
mining_rounds: 3
