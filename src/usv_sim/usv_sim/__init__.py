"""usv_sim."""
