"""What every FMU of the project says about itself: version, author, license and build time.

The modelDescription attributes ``version``, ``author``, ``license`` and ``generationDateAndTime``;
the SSP packages and the closed-loop FMU of ``orchestration.interop`` write the same. Standard
library only, so the builder can read the version without importing a slave.
"""
import datetime
import os

PACKAGE_VERSION = "0.1.0"
AUTHOR = "flexarm-cosim contributors"
LICENSE = "BSD-2-Clause"


def generation_time() -> str:
    """UTC build time; SOURCE_DATE_EPOCH, when set, makes it reproducible."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    moment = (datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc) if epoch
              else datetime.datetime.now(datetime.timezone.utc))
    return moment.strftime("%Y-%m-%dT%H:%M:%SZ")
