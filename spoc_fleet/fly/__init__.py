"""Flying the swarm: the companion agent (one per copter), its safety layer, and the fleet coordinator."""
