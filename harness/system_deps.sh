#!/usr/bin/env bash
# System packages `make` needs beyond a bare Python image: Debian's libllvm19, for Mitsuba's
# llvm_ad_rgb variant (reference renders and ray_intersect checks without a GPU). Dr.Jit 1.5
# refuses LLVM 14 and crashes on 15/16, which is what Debian 12 has by default; libllvm19 is
# in the main archive of Debian 12 and 13. Installs it where it is missing and we may (root,
# or password-less sudo); otherwise says in one line what to install and goes on (the tests
# that need it are then skipped with the same advice).
set -u
for d in /usr/lib/x86_64-linux-gnu /usr/lib/aarch64-linux-gnu /usr/lib64 /usr/lib /usr/local/lib; do
  for f in "$d"/libLLVM-19.so* "$d"/libLLVM-[2-9][0-9].so* "$d"/libLLVM.so.19* "$d"/libLLVM.so.[2-9][0-9]*; do
    [ -e "$f" ] && exit 0
  done
done
msg="photonbench: Mitsuba's llvm_ad_rgb variant needs LLVM >= 19 (LLVM 14-16 do not work)"
if ! command -v apt-get >/dev/null 2>&1; then
  echo "$msg: install LLVM 19's shared library with your package manager; tests that need it will be skipped" >&2
  exit 0
fi
if [ "$(id -u)" = 0 ]; then
  sudo=""
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  sudo="sudo -n"
else
  echo "$msg: run 'sudo apt-get install libllvm19' (Debian 12/13), then make again; tests that need it will be skipped" >&2
  exit 0
fi
echo "photonbench: installing Debian's libllvm19 (for Mitsuba's llvm_ad_rgb variant)" >&2
export DEBIAN_FRONTEND=noninteractive
if ! $sudo apt-get install -y -q --no-install-recommends libllvm19 >/dev/null 2>&1; then
  $sudo apt-get update -q >/dev/null 2>&1
  if ! $sudo apt-get install -y -q --no-install-recommends libllvm19 >/dev/null; then
    echo "$msg: 'apt-get install libllvm19' failed (see above); tests that need it will be skipped" >&2
  fi
fi
exit 0
