"""Bag input and output: rosbag2 with MCAP storage through rosbags, recovery with mcap."""
