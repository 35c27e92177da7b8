"""The built-in study protocols (every `NAME.toml` here is the built-in `NAME`: `design.BUILTIN`): TOML files, shipped with the package as
`commplan_study.protocols` (pyproject.toml maps this folder there) and read by name with
`commplan_study.design.protocol.load_protocol`."""
