"""Rendering: demos in, one LeRobot dataset out (:mod:`.renderer`), with its config, action composition at
other
frame rates, cleaning report, and the dataset format's writer and reader (:mod:`.lerobot_io`)."""
