"""Fake buses on their routes: the route plan, the safety driver, the supervised closed loop,
disengagement mining, clip cutting, hotspot passes (docs/FLEET.md)."""
