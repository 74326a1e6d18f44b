"""inpaint_planes: multi-view object removal by inpainting in shared rectified planes
(thesis chapter 3). Provides the editor ``inpaint`` and the benchmark ``inpaint``.

The stages, in the order the data flows: selection (masks), planes (3.3.1), assignment
(3.3.2), extents and cascaded resolution (3.4.1), resampling and source labelling (3.4.2),
patchmatch inpainting (3.4.3), proxy filling (3.4.3.3), reprojection into the inputs
(3.4.4), camera clusters (3.5)."""
