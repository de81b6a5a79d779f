"""The simulated UGV: differential-drive kinematics and command intake (coming in issue 3)."""
