"""The tracker of thesis chapter 3: targets, motion models, the particle-filter bank, detection
and the per-frame loop that ties them together (``tracker.Tracker``)."""
