#!/bin/sh
# Cargo runner for thumbv7em-none-eabihf (see .cargo/config.toml): boots the firmware ELF in
# QEMU's mps2-an386 (Cortex-M4F) with semihosting, no probe needed.
#
#   cargo run -p firmware --profile firmware --target thumbv7em-none-eabihf [-- REQUESTS [REPLIES]]
#
# Cargo calls `qemu-run.sh ELF [ARGS...]`; every ARG is forwarded as a semihosting argument
# (`arg=firmware,arg=ARG,...`, read by the image with SYS_GET_CMDLINE). With no ARGS the image
# runs its built-in self-check. `-icount shift=0` makes virtual time advance exactly 1 ns per
# guest instruction, so the SysTick-based instruction counts the image prints are
# deterministic. QEMU's exit status is the image's (semihosting SYS_EXIT: 0 = success).
# Set QEMU_TIMEOUT (seconds, default 300) to bound a run.
set -eu
elf="$1"
shift
cfg="enable=on,target=native"
if [ "$#" -gt 0 ]; then
    cfg="$cfg,arg=firmware"
    for a in "$@"; do
        # QEMU option values escape a comma by doubling it.
        esc=$(printf '%s' "$a" | sed 's/,/,,/g')
        cfg="$cfg,arg=$esc"
    done
fi
exec timeout "${QEMU_TIMEOUT:-300}" qemu-system-arm \
    -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
    -icount shift=0 \
    -semihosting-config "$cfg" \
    -kernel "$elf"
