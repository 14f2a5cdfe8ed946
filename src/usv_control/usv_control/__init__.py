"""usv_control."""
