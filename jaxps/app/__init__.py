"""The application layer: named experiments (presets), ``jaxps run`` and its outputs.

``presets`` holds the named experiments as data, ``workflow`` runs one end to end and
writes its files, ``report`` turns a run into ``summary.json`` and the printed table, and
``cli`` is the command line. The library (``jaxps``) does not import this package.
"""
