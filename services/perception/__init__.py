"""The perception service: Mask R-CNN instances -> map-frame constraint objects (see README.md)."""
