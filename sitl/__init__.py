"""The SITL harness, on top of every other package: the launcher (``sitl``), the scenario
driver and safety pilot, stand-ins for outside parts (motion capture, a lossy link), the
flight report, the paper's experiments and the fault campaign."""
