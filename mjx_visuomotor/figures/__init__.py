"""Figures: pictures made from the system's outputs (the render grid; later, learning curves)."""
