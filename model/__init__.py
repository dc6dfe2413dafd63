"""FishDreamer: fisheye semantic completion (outpainting + segmentation beyond the FoV).

Pure ML and imaging. Nothing in this package imports from ``service``.
"""
