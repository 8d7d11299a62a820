"""The shipped files — the restorers and their metadata, the web viewer, the vendored
Pannellum and Marzipano with their licences, the icon — installed as the package
editor.resources (see setup.py) and read through editor.paths.resource."""
