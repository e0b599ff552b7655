"""Scenario data types (``types``: frozen, shapes documented) and their JSON files
(``serialization``, checked fast by ``fast_schema``)."""
