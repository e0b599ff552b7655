"""Scenario generation: hotspot templates at places on routes, traffic, and the generator that
lets the expert drive each scene so its log is the "human" demonstration.

It sits above the simulator and the planners because it runs them (``generate_scenarios``).
"""
