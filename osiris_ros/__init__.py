"""Osiris: six-layer 3D scene graphs of row-crop farms (Mukuddem & Amayo)."""
