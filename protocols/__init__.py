"""The built-in study protocols (`hri2020`, `quick`): TOML files, shipped with the package as
`commplan_study.protocols` (pyproject.toml maps this folder there) and read by name with
`commplan_study.design.protocol.load_protocol`."""
