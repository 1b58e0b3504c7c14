"""mocap's built-in file formats, registered under the ``mocap.converters`` entry-point group.

One module or package per format (``bvh``, ``fbx/``, ``gltf/``, ``usd``); each exposes the
:class:`mocap.pipeline.formats.Format` it registers (``converters/README.md``: how to add one). Files <-> Motion only:
no physics here.
"""
