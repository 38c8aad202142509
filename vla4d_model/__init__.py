"""vla4d_model: a compact VLA-4D (Fourier space-time embedding, cross-attention fusion, small transformer,
action
head for [dx, dtheta, grip, dt]) trained on vla4d datasets and evaluated in closed loop in LIBERO."""
