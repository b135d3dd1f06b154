"""Bodies from joint positions: keypoint layouts, the fitting problem and its solver."""
