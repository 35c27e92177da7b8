"""The study runner: the manifest (`manifest`), the study directory (`directory`), where trials run
(`executors`), running and resuming a study (`study`), and one participant's session (`session`)."""
