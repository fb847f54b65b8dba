"""What a mission leaves to look at: the MCAP log, replay, the Rerun view, plan exports, plots."""
