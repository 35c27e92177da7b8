"""The built-in study protocols (`hri2020`, `hri2020-live`, `hri2020-pool`, `quick`, `demo`, `hri2020-tuned`, `hri2020-personal`): TOML files, shipped with the package as
`commplan_study.protocols` (pyproject.toml maps this folder there) and read by name with
`commplan_study.design.protocol.load_protocol`."""
