"""The generic online solver: DESPOT, its compiled search, the belief-updater interface."""
