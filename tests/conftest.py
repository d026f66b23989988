import os

from hypothesis import settings

# Property tests check invariants, not speed: a shared, loaded machine must not fail them on
# Hypothesis's per-example deadline. On CI the examples are derandomized, so a run is
# reproducible; locally they keep exploring new ones.
settings.register_profile("ssrl", deadline=None)
settings.register_profile("ssrl-ci", deadline=None, derandomize=True)
settings.load_profile("ssrl-ci" if os.environ.get("CI") else "ssrl")
