#!/usr/bin/env bash
# System packages (Debian names) for rsip, installed with apt-get when they are missing and we are
# root; otherwise it says what to install. Prints nothing when everything is there already.
#   required: the libraries MuJoCo's off-screen EGL rendering needs (missing and not installable:
#             exit 1), and Python >= 3.11 with venv.
#   optional, with --browser (as `make test` runs it): chromium, for the test that loads the
#             report (index.html) in a headless browser; the test is skipped, with a message,
#             where it is missing. A failed or impossible install of it is reported and does not
#             fail the set-up. `make reproduce` does not need it and does not wait for it.
set -euo pipefail
browser=0
for arg in "$@"; do
  case "$arg" in
    --browser) browser=1 ;;
    *) echo "setup_system.sh: unknown argument $arg (only --browser)" >&2; exit 2 ;;
  esac
done
python3 -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
  echo "rsip needs Python >= 3.11 (found $(python3 --version 2>&1))" >&2; exit 1; }
python3 -m venv --help >/dev/null 2>&1 || { echo "python3-venv is missing: apt-get install python3-venv" >&2; exit 1; }

required="libegl1 libegl-mesa0 libgl1-mesa-dri libgles2"
optional="chromium"

have_dpkg() { command -v dpkg-query >/dev/null 2>&1; }
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
missing_of() {
  local out="" p
  for p in "$@"; do installed "$p" || out="$out $p"; done
  echo "$out"
}

# Without dpkg we cannot tell what is installed (not Debian): say what is needed, do not fail.
if ! have_dpkg; then
  echo "not a Debian system (no dpkg-query): make sure the equivalents of $required are installed" \
       "(MuJoCo's EGL rendering)$([ "$browser" = "1" ] && echo ', and optionally chromium')" >&2
  exit 0
fi

missing_req=$(missing_of $required)
missing_opt=""
if [ "$browser" = "1" ]; then
  command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || missing_opt=$(missing_of $optional)
fi
[ -z "$missing_req$missing_opt" ] && exit 0

can_apt=0
[ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1 && can_apt=1

apt_install() {  # apt-get install ARGS..., quiet: its output is shown only when it fails
  local log
  log=$(mktemp)
  if DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >"$log" 2>&1; then
    rm -f "$log"; return 0
  fi
  tail -n 20 "$log" >&2; rm -f "$log"; return 1
}

if [ "$can_apt" = "1" ]; then
  apt-get update -qq >/dev/null 2>&1 || echo "apt-get update failed; trying the install anyway" >&2
fi

if [ -n "$missing_req" ]; then
  if [ "$can_apt" = "1" ]; then
    echo "installing EGL libraries:$missing_req"
    apt_install $missing_req || { echo "could not install$missing_req (needed for rendering)" >&2; exit 1; }
  else
    echo "missing system packages for off-screen rendering:$missing_req" >&2
    echo "install them with: sudo apt-get install$missing_req" >&2
    exit 1
  fi
fi

if [ -n "$missing_opt" ]; then
  if [ "$can_apt" = "1" ]; then
    echo "installing$missing_opt (the report's headless-browser test)"
    # without Recommends: 25 packages instead of 131 (bookworm); enough for headless use
    apt_install --no-install-recommends $missing_opt || echo "could not install$missing_opt; the browser test will be skipped" >&2
  else
    echo "optional:$missing_opt is not installed (the report's headless-browser test will be skipped);" \
         "install it with: sudo apt-get install$missing_opt" >&2
  fi
fi
exit 0
