"""Features for the rigid part mixtures model: FHOG (full 32 and reduced 10 channels), pyramids, and
fast multi-template convolution (RPMM paper, sections 4.1 Step 1, 5.2, 6.2)."""

from surgvision.features.conv import check_templates, convolve, convolve_direct, convolve_same_size
from surgvision.features.fhog import check_image, fhog, pad_features
from surgvision.features.pyramid import FeaturePyramid, feature_pyramid

__all__ = ["FeaturePyramid", "check_image", "check_templates", "convolve", "convolve_direct", "convolve_same_size",
           "feature_pyramid", "fhog", "pad_features"]
