"""Pictures made from frame records and results: `drawing` (overlays of detections and decisions on frames, for
`predict --annotate` and the live preview), `skeleton_image` (the skeleton baseline's input: one frame's selected
detections drawn on black, also written by `render-skeleton`) and `plots` (training curves, ROC and confusion
matrices as PNG). Pure functions of their inputs, apart from the atomic PNG writes in `plots`."""
