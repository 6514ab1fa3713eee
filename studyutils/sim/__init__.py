"""Simulation of the study data: terrain, AUV dynamics, MBES sonar, datasets (paper Sec. VII-A)."""
