"""What a run writes and reads back: CSV and VTKHDF outputs, checkpoints, the PNG figures."""
