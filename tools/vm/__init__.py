"""VM harness for real SocketCAN tests (see vcan-vm.sh and harness.py)."""
