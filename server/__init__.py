"""The controller server: vision, planning, control, and (later) its network shell."""
