"""mocap's built-in stages, registered under the ``mocap.stages`` entry-point group.

``import`` reads a file with the registered reader for its extension; ``export`` writes with the
configured writers. Later stages (map, track, preview) plug in the same way.
"""
