"""The scenario templates, one per kind (``dtccl.world.routes.types``): ``nominal`` and the six
hotspots. Each module holds its template and the check whether a place can hold its cue;
``dtccl.generation.templates`` re-exports them (``TEMPLATES`` by kind)."""
