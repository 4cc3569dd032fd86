"""Looking at runs: figures, animations and exports (MCAP, rosbags).
"""
