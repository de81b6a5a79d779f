"""The simulated UGV: differential-drive kinematics, command intake and its process."""
