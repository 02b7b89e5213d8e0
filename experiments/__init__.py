"""The experiments, beside the flight package: the in-process closed-loop runner, the core loop
on the estimate, metrics, the flight record, plots, the SITL + companion loopback driver and the
``dsam-sim`` command. The flight package (``dsam_companion``) never imports this package; it
needs the plotting extra (``pip install 'dsam_companion[sim]'``)."""
