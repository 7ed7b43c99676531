#!/usr/bin/env bash
# The page tests drive a real headless Chromium through Playwright. Playwright's own browser
# download is not used: the distribution's `chromium` package is. This installs it where it
# can (root with apt-get, as on CI) and otherwise says what is missing; the page tests then
# skip with the same words, and every other test runs.
set -u
for candidate in chromium chromium-browser google-chrome; do
    if command -v "$candidate" >/dev/null 2>&1; then
        exit 0
    fi
done
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "magman set-up: installing the distribution's chromium for the page tests (apt-get)"
    if apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1; then
        exit 0
    fi
    echo "magman set-up: apt-get could not install chromium; the browser tests will be skipped" >&2
    exit 0
fi
echo "magman set-up: no chromium found and not root with apt-get here;" >&2
echo "  install it (Debian/Ubuntu: sudo apt-get install chromium) to run the browser tests;" >&2
echo "  they are skipped until then" >&2
exit 0
