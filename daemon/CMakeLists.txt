# daemon: see docs/ARCHITECTURE.md. Owned by its issue; empty until it lands.
