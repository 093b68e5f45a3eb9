#!/bin/sh
# Boots a controller image in QEMU: the cargo runner for thumbv7em-none-eabihf
# (.cargo/config.toml), and the one place that says how each board's image runs in QEMU.
#
#   qemu-run.sh [--board mps2-an386|stm32f4] [--serial SPEC] ELF [ARGS...]
#   cargo run -p firmware --profile firmware --target thumbv7em-none-eabihf [--bin stm32f4] [-- ARGS]
#
# mps2-an386 (the `mps2_an386` image, the default): QEMU's mps2-an386 (Cortex-M4F) with
#   semihosting; every ARG is forwarded as a semihosting argument (`arg=firmware,arg=ARG,...`,
#   read by the image with SYS_GET_CMDLINE): none = the self-check, `REQUESTS [REPLIES]`,
#   `uart`, `overflow`, `hang` (firmware/README.md). UART0 is QEMU's first serial port, on
#   --serial SPEC (default `none`; `sapo controller --qemu` boots `uart` with a unix socket).
#   QEMU's exit status is the image's (semihosting SYS_EXIT: 0 = success; the panic and
#   HardFault handlers exit with failure).
# stm32f4 (the `stm32f4` image): QEMU's netduinoplus2 (an STM32F405). No semihosting, so no
#   ARGS; USART2, the controller link, is QEMU's *second* serial port (the first is USART1):
#   --serial SPEC (default `pty`: QEMU prints the /dev/pts/N to give `sapo controller
#   --port`; or e.g. `unix:/tmp/usart2.sock,server=on,wait=off` for `--socket`). Runs until
#   QEMU is stopped.
#
# Without --board, the board is read from the ELF's entry point (0x08xxxxxx: stm32f4).
# `-icount shift=0` makes virtual time advance exactly 1 ns per guest instruction, so the
# instruction counts the image measures and its watchdog's timing are deterministic.
# QEMU_TIMEOUT (seconds, default 300) bounds a run; QEMU_TIMEOUT=0 runs QEMU itself with no
# bound (for a caller that stops it).
set -eu
board=""
serial=""
while [ "$#" -gt 0 ]; do
    case "$1" in
        --board) board="$2"; shift 2 ;;
        --serial) serial="$2"; shift 2 ;;
        *) break ;;
    esac
done
if [ "$#" -lt 1 ]; then
    echo "usage: qemu-run.sh [--board mps2-an386|stm32f4] [--serial SPEC] ELF [ARGS...]" >&2
    exit 2
fi
elf="$1"
shift
if [ -z "$board" ]; then
    # e_entry, bytes 24..27 of an ELF32 header.
    entry=$(od -An -tx4 -j24 -N4 "$elf" | tr -d ' ')
    case "$entry" in
        08*) board=stm32f4 ;;
        *) board=mps2-an386 ;;
    esac
fi
case "$board" in
    mps2-an386)
        cfg="enable=on,target=native"
        if [ "$#" -gt 0 ]; then
            cfg="$cfg,arg=firmware"
            for a in "$@"; do
                # QEMU option values escape a comma by doubling it.
                esc=$(printf '%s' "$a" | sed 's/,/,,/g')
                cfg="$cfg,arg=$esc"
            done
        fi
        set -- -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none \
            -serial "${serial:-none}" -icount shift=0 -semihosting-config "$cfg" -kernel "$elf"
        ;;
    stm32f4)
        if [ "$#" -gt 0 ]; then
            echo "qemu-run.sh: the stm32f4 image takes no arguments (no semihosting): $*" >&2
            exit 2
        fi
        set -- -machine netduinoplus2 -nographic -monitor none \
            -serial null -serial "${serial:-pty}" -icount shift=0 -kernel "$elf"
        ;;
    *)
        echo "qemu-run.sh: unknown board '$board' (mps2-an386 or stm32f4)" >&2
        exit 2
        ;;
esac
if [ "${QEMU_TIMEOUT:-300}" = 0 ]; then
    exec qemu-system-arm "$@"
fi
exec timeout "${QEMU_TIMEOUT:-300}" qemu-system-arm "$@"
