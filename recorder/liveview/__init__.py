"""The field live view: what the recorder captures, shown at a low rate in Rerun's web viewer.

The recorder's side (`feed`) only hands preview copies to a bounded queue and never waits for the
view; everything that imports rerun or the decoder (`view`, `process`) runs in a separate process,
so a slow browser, a stalled network or a crashed view can cost preview frames, never capture data.
"""
