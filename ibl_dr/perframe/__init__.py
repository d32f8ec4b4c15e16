"""perframe."""
