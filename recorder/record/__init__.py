"""The field recorder: Velodyne UDP and cameras into MCAP files, without loss, through faults.

Imports nothing of the processing stack (open3d, pycolmap, onnxruntime, kiss-icp, rerun), so it starts
fast on a small field computer and cannot fail for a reason that processing causes.
"""
