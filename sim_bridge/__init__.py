"""Simulation for SPOC fleet: the vectorised batch simulator and (later) the JSBSim world behind MAVLink."""
