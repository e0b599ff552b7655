"""Closed-loop simulation: bus dynamics, tracker, traffic agents, the batched simulator."""
