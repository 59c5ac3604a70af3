"""Infrastructure design (``vispos design``): the search space of camera and landmark layouts, the coverage and
mission objectives, the searches and baselines, and the validation of a design on rendered frames
(docs/design.md)."""
