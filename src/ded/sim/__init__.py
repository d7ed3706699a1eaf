"""The simulator room: a SUMO scenario (typed config, network and demand files), its recordings written
in NGSIM's classic layout, and the traffic statistics that compare them with real NGSIM."""
