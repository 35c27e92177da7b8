"""The human of a trial, what every domain's shares: the interface (`base.HumanSource`), the
distributions of a population, a recorded track (`recording`), and what a person at a browser
page and the trial loop share (`channel`). Each domain's people are its own
(`commplan_study.domains.NAME`)."""
