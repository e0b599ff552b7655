"""The bus world, as data: road networks, bus routes on them, scenarios, and the names a user
reaches them by.

- ``map``: the road-network model (``types``) and its builders (SUMO import, the procedural
  corridor, an OSM extract through ``netconvert``), the on-disk map cache.
- ``routes``: a bus route on a map: its lanes (``geometry``), its arc-length reference, bus
  feasibility and the places along it (``reference``), routes from a SUMO bus line.
- ``scenes``: the scenario data types and their JSON files.
- ``catalogue``: networks and routes by name, the shipped ones and a user's world; the route
  survey that freezes the shipped routes.
- ``render``: matplotlib pictures of a map and a route.

The layers run ``map`` < ``routes`` < ``scenes`` | ``catalogue`` < ``render`` (import-linter
holds them). Scenes are *built* above the simulator and the expert, in ``dtccl.generation``.
"""
