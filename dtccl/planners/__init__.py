"""Planners behind one interface: the expert ("human driver") and, later, the learned one."""
