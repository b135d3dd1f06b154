"""Pose specs, keyframe timelines and frame sequences: documents -> frames to pose."""
