"""Shared pytest configuration (keep minimal: several test files rely on it)."""


def pytest_configure(config):
    # long learning checks: each slow test also skips itself unless SB3_IRP_SLOW=1
    config.addinivalue_line("markers", "slow: long learning check, skipped unless SB3_IRP_SLOW=1")
