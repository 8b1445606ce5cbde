"""The EtherCAT backend on pysoem: 6 CiA 402 joint drives + 1 ATI Axia80 (docs/ethercat.md)."""
