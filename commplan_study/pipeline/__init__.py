"""The study end to end: stages that resume (`stages`), the replication (`replicate`), its results page (`results`)."""
