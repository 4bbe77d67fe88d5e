"""Flight review: loading records, metrics, figures and the HTML report (``companion review``).

Entry points: :func:`companion.review.api.review` (the report) and
:func:`companion.review.metrics.compute_summary` (``summary.json`` at the end of a flight).
Importing this package does nothing; import the submodules.
"""
