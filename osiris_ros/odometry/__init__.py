"""Stereo ORB visual odometry and keyframe selection (paper III-A).

features (bucketed ORB) -> stereo (row-constrained sub-pixel matching, triangulation) ->
tracking (local map, PnP RANSAC + LM) -> keyframes (selection) -> vo (StereoVO stage);
world (camera mount, ground plane), external (odometry-topic source), sync (stamp pairing),
offline (bag runner + evo evaluation).
"""
