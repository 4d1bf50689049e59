"""Test-suite settings: draw figures off screen."""

import matplotlib

matplotlib.use("Agg")
