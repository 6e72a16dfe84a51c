"""The offline protocol of Section IV-A: samples, calibration, the engine, one run."""
