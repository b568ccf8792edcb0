"""Geometry: pinhole camera, SE(3)/Sim(3) helpers, projection and induced flow."""
