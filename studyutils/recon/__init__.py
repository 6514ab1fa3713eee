"""Reconstruction: diffusion model, baselines and metrics (paper Sec. IV, VII-B)."""
