"""The studies (table, robustness, vs-trajectory, refine, workspace maps), campaigns,
and the engine they all map with.
"""
