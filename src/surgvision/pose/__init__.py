"""Tool pose in surgical video: the rigid part mixtures model (Wesierski & Jezierska, MedIA 2018).

Present: the model and its files (:mod:`.model`), shaft pooling (Step 2, Algorithm 1, and the four
other pooling rules of sec. 5.4.2, :mod:`.pooling`), the composition of Eq. 4-5 (:mod:`.dp`),
oriented-box NMS (:mod:`.nms`), the detector with keypoint, shaft and skeleton transfer
(:mod:`.detect`), frames from images and videos (:mod:`.frames`), ``pose detect`` (:mod:`.jobs`),
the paper's metrics KT, strictPCP, KBB, APK and K+ (:mod:`.metrics`) and ``pose evaluate``
(:mod:`.evaluate`), and the LAPA annotations as COCO keypoints (:mod:`.sznitman2012`). Learning
models from annotated video is still to come.
"""
