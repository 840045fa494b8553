"""Stand-in for ``mobile_base_sdk``, installed on ``sys.modules`` only when the real one is absent.

``reachy_sdk`` 0.7.0 imports ``mobile_base_sdk.MobileBaseSDK`` at module level but uses it only
with ``ReachySDK(..., with_mobile_base=True)``.  The real package pins numpy <= 1.26.4, which
cannot live beside placo (numpy >= 2.3) and rerun-sdk (numpy >= 2), so cernet installs
reachy-sdk with ``--no-deps`` and puts this module in its place (docs/reachy.md).
"""


class MobileBaseSDK:
    def __init__(self, *args, **kwargs):
        raise ImportError(
            "mobile_base_sdk is not installed (cernet drives the arm only; install mobile-base-sdk to use with_mobile_base=True)"
        )
