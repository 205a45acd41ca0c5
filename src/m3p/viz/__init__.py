"""Plots and animations drawn from episode logs; the only package that imports matplotlib."""
