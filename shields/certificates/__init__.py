"""The continuum verification's certificates (:mod:`shields.continuum`), one ``.npz`` per config, re-checked by
``tests/test_continuum.py``; ``python benchmarks/continuum.py --only NAME --save shields/certificates`` writes one."""
