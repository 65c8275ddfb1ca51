"""Helpers shared by the tests (no tests here): inputs, independent reference computations, test-only callbacks."""
