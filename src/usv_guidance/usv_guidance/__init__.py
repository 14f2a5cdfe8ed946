"""usv_guidance."""
