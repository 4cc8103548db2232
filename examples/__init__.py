"""Examples of using Osiris from other programs (planner_node.py: the pattern for planners)."""
