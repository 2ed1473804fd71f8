"""Learning to grasp by exploration (thesis Chapter 4, SPEC §5 and §10).

Filled in module by module; see the modules' docstrings.
"""
