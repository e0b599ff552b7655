"""The bus world: road networks, routes, scenarios."""
