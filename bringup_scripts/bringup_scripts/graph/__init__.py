"""The ROS 2 graph: bring-up (pkm up), the goal client, the recorder and replay nodes,
scenarios.
"""
