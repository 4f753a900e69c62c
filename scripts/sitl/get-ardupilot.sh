#!/usr/bin/env bash
# Get the ArduPilot source tree that scripts/sitl/build-ardupilot.sh builds: the superproject at
# the pinned commit and the submodules `./waf copter` on board sitl needs, each at the commit the
# superproject records for it. Everything else in .gitmodules (ChibiOS, gtest, gbenchmark, gsoap,
# Micro-CDR, Micro-XRCE-DDS-Client, CrashDebug) is left out: the SITL build does not use it.
#
#   scripts/sitl/get-ardupilot.sh /path/to/ardupilot                        # from github.com
#   scripts/sitl/get-ardupilot.sh --base /work/.mirror /path/to/ardupilot   # from local mirrors
#   ARDUPILOT_SRC=/path/to/ardupilot scripts/sitl/build-ardupilot.sh        # then build
#
# Where each repository is looked for, in order (the first that has the commit is used, and the
# output says when it was not the first):
#   superproject   tysaty/ardupilot (the fork the notes were measured on), then ArduPilot/ardupilot
#   DroneCAN/*     as .gitmodules spells it (DroneCAN/...), then dronecan/... (the local mirrors
#                  and fetch know only the lower-case owner; github.com takes either)
#   ardupilot/*    then ArduPilot/...
# modules/lwip: the commit 64a9c787 records (a6bf350c) is not in ArduPilot/lwip; when no source
# has it, lwip master e29870c1 is checked out instead (the tree in tests/sitl/ARDUPILOT_NOTES.md
# was built with it) and SOURCES.txt says SUBSTITUTE.
#
# `--help` for the options (base URL, URL layout, another commit). Idempotent. Exit 1 on any
# failure, naming the repository, the URLs tried and the commit.
set -euo pipefail
GS_PROG=get-ardupilot.sh
# shellcheck source=scripts/sitl/getsrc-lib.sh
source "$(dirname "$0")/getsrc-lib.sh"

GS_COMMIT=64a9c7877bcfd358903a0dbbe6c67711fc0838e5
GS_SUPER='tysaty/ardupilot
ArduPilot/ardupilot'
GS_PROBE=libraries/AP_HAL_SITL/HAL_SITL_Class.cpp
GS_SUBS='. modules/waf waflib/Context.py
. modules/mavlink message_definitions/v1.0/ardupilotmega.xml
modules/mavlink pymavlink generator/mavgen.py
. modules/DroneCAN/libcanard canard.c
. modules/DroneCAN/dronecan_dsdlc dronecan_dsdlc.py
. modules/DroneCAN/pydronecan dronecan/__init__.py
. modules/DroneCAN/DSDL uavcan/protocol/341.NodeStatus.uavcan
. modules/littlefs lfs.c
. modules/lwip src/core/tcp.c'
GS_ALTS='DroneCAN dronecan
ardupilot ArduPilot'
GS_SUBST='modules/lwip a6bf350c679ed8ba042ad58bf81cc540d61bb605 e29870c15e8bf28eac9c811dd236c474f3f2008f'

gs_main "$@"
