"""The learners (BC, PPO, GAIL, BC-GAIL) and what they save; torch lives here, not in mjdrive/."""

from mjdrive.utils.installed import check as _check_installed

_check_installed()
