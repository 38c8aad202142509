"""vla4d_data: LIBERO demonstrations in, spatiotemporal LeRobot datasets out."""
