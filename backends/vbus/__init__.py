"""A virtual EtherCAT bus: emulated slaves (6 CiA 402 drives, 1 ATI Axia80) on a veth end.

Protocol core (frames, ESC registers, SII, mailbox/CoE, the ring, the raw socket) and the
devices (object dictionaries, drive and sensor models, the simulator plant, the emulator
process and its control socket). `python -m backends.vbus --ifname IF` runs the emulator.
"""
