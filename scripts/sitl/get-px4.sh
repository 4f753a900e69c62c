#!/usr/bin/env bash
# Get the PX4 source tree that scripts/sitl/build-px4.sh builds: the superproject at v1.15.2
# (4817c061) and the submodules px4_sitl_default (SIH) needs, each at the commit the superproject
# records for it. The other 19 submodules (NuttX, gazebo, cyphal, crypto, zenoh, ...) are left
# out: build-px4.sh builds with GIT_SUBMODULES_ARE_EVIL=1 and does not need them. Micro-CDR is not
# a submodule: the Micro-XRCE-DDS client's CMake clones it at build time (build-px4.sh points that
# clone at a local mirror when there is one).
#
#   scripts/sitl/get-px4.sh /path/to/px4                         # from github.com
#   scripts/sitl/get-px4.sh --base /work/.mirror /path/to/px4    # from local mirrors
#   PX4_SRC=/path/to/px4 scripts/sitl/build-px4.sh               # then build (it tags v1.15.2)
#
# Where each repository is looked for, in order (the first that has the commit is used, and the
# output says when it was not the first):
#   superproject   Lqs66/PX4-1.15.2 (the fork the notes were measured on; no tags), then
#                  PX4/PX4-Autopilot
#   src/modules/uxrce_dds_client/Micro-XRCE-DDS-Client: PX4/Micro-XRCE-DDS-Client, as
#                  .gitmodules says (PX4's fork, branch px4, not eProsima's), then
#                  eProsima/Micro-XRCE-DDS-Client
#   ardupilot/*    (mavlink's nested pymavlink) then ArduPilot/...
#   px4/*          then PX4/...
#
# `--help` for the options (base URL, URL layout, another commit). Idempotent. Exit 1 on any
# failure, naming the repository, the URLs tried and the commit.
set -euo pipefail
GS_PROG=get-px4.sh
# shellcheck source=scripts/sitl/getsrc-lib.sh
source "$(dirname "$0")/getsrc-lib.sh"

GS_COMMIT=4817c0618a1286846116e90c6eb8919efaa013cf
GS_SUPER='Lqs66/PX4-1.15.2
PX4/PX4-Autopilot'
GS_PROBE=boards/px4/sitl/default.px4board
GS_SUBS='. src/modules/mavlink/mavlink message_definitions/v1.0/common.xml
src/modules/mavlink/mavlink pymavlink generator/mavgen.py
. src/modules/uxrce_dds_client/Micro-XRCE-DDS-Client CMakeLists.txt
. src/lib/events/libevents libs/cpp/parse/parser.h
. src/drivers/gps/devices src/gps_helper.h
. src/lib/heatshrink/heatshrink heatshrink_decoder.c'
GS_ALTS='PX4/Micro-XRCE-DDS-Client eProsima/Micro-XRCE-DDS-Client
ardupilot ArduPilot
px4 PX4'
GS_SUBST=''

gs_main "$@"
