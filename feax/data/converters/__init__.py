"""Real-data converters into the scene format: NAVSIM / OpenScene (`navsim`), CommonRoad (`commonroad`),
and what they share (`common`). Each needs its optional extra (``pip install "feax[navsim]"``,
``"feax[commonroad]"``); nothing here is imported by the rest of feax until a conversion runs.
"""
