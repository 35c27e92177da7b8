"""The domains, one folder each (`kitchen`, `movers`), registered by name in
`commplan_study.registry` and built on `commplan_study.domain.Domain`."""
