"""A bus route on a map: its lanes and centerline (``geometry``), its arc-length reference, bus
feasibility and places (``reference``), routes from what a user has (``line_import``)."""
