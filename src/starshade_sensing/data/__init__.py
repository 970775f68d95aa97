"""Shipped data files of starshade_sensing (conservative_curve.json: see shear.py)."""
