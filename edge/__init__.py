"""The Raspberry Pi side: read the UWB tag, filter and score ranges, publish them."""
