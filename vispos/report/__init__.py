"""The report: figures and the HTML report of ``vispos reproduce`` (one module per section, the report model in
``html``, shared drawing helpers in ``layout`` and ``views``), and the figures the commands write beside their
results (``campaign``: a validation campaign's; ``design``: a design run's; ``renderer``: the renderer study's;
``calibration``: Figs. 5 and 6). The sections obtain their results from :mod:`vispos.studies`."""
