"""Recordings of dectrig-net runs with Rerun.

- ``viz.logger``: the logger process (``dectrig logger``), zenoh in, Rerun out;
- ``viz.recorder``: observations to batched Rerun columns (no zenoh);
- ``viz.blueprint``: the default layout after the paper's figures;
- ``viz.schema``: entity paths, timeline and colours shared by writer and readers;
- ``viz.sinks``: file and loopback gRPC sinks, the default recording path;
- ``viz.cdf``: the cumulative distribution D(T, t) of inter-transmission times;
- ``viz.inspect``: a recording back to the run summary (``dectrig inspect``);
- ``viz.report``: PNG figures of a recording (``dectrig report``, needs matplotlib).
"""
