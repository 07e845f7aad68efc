"""Tool pose in surgical video: the rigid part mixtures model (Wesierski & Jezierska, MedIA 2018).

Present so far: shaft pooling (Step 2, Algorithm 1, and the four other pooling rules of sec. 5.4.2)
and non-maximum suppression of oriented boxes. The model, the dynamic programming of Step 3, keypoint
transfer and learning are still to come.
"""
