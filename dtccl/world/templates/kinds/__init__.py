"""The scenario templates, one per kind (``dtccl.world.route_types``): ``nominal`` and the six
hotspots. Each module holds its template and the check whether a place can hold its cue;
``dtccl.world.templates`` re-exports them (``TEMPLATES`` by kind)."""
