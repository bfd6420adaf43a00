"""Learner health: ``rules`` (what a sick run looks like) and ``monitor`` (the rules
applied as a run trains, and to a finished run's metrics). Nothing is imported here."""
