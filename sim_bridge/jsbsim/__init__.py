"""The JSBSim FINken: parameters (finken.toml), the generated aircraft XML and the FDM wrapper."""
