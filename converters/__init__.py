"""mocap's built-in file formats, registered under the ``mocap.converters`` entry-point group.

One module per format; each exposes a :class:`mocap.pipeline.formats.Format`. Files <-> Motion only:
no physics here.
"""
