"""Features for the rigid part mixtures model: FHOG (full and reduced), pyramids, and fast
multi-template convolution (RPMM paper, sections 4.1 Step 1, 5.2, 6.2)."""
