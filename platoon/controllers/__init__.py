"""Platoon controllers: linear feedback, DMPC and a certified neural network (``registry`` parses specs)."""
