"""The road-network model (``types.RoadMap``) and what builds it: the SUMO importer, the
procedural corridor, OSM through ``netconvert``, the shared geometry helpers, the disk cache."""
