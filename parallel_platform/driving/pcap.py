"""Classic pcap captures of UDP datagrams: the payloads read out, and written back."""

from pathlib import Path
import struct

_PCAP_MAGIC = {b'\xd4\xc3\xb2\xa1': ('<', 1e-6), b'\xa1\xb2\xc3\xd4': ('>', 1e-6),
               b'\x4d\x3c\xb2\xa1': ('<', 1e-9), b'\xa1\xb2\x3c\x4d': ('>', 1e-9)}
#: Link-layer header types read: BSD loopback, Ethernet, raw IP, Linux cooked v1 and v2.
PCAP_LINKTYPES = {0: 'null', 1: 'ethernet', 101: 'raw', 113: 'linux_sll', 276: 'linux_sll2'}
LINKTYPE_RAW = 101


def _ip_payload(linktype, frame, order):
    """The IP packet inside one link-layer frame, or None for anything else."""
    if linktype == 0:
        family = struct.unpack(order + 'I', frame[:4])[0] if len(frame) >= 4 else None
        return frame[4:] if family in (2, 24, 28, 30) else None
    if linktype == 101:
        return frame
    if linktype == 1:
        offset, ethertype = 12, None
        while len(frame) >= offset + 2:
            ethertype = struct.unpack('>H', frame[offset:offset + 2])[0]
            if ethertype in (0x8100, 0x88A8):      # VLAN tags
                offset += 4
                continue
            break
        return frame[offset + 2:] if ethertype in (0x0800, 0x86DD) else None
    if linktype == 113:
        protocol = struct.unpack('>H', frame[14:16])[0] if len(frame) >= 16 else None
        return frame[16:] if protocol in (0x0800, 0x86DD) else None
    if linktype == 276:
        protocol = struct.unpack('>H', frame[:2])[0] if len(frame) >= 20 else None
        return frame[20:] if protocol in (0x0800, 0x86DD) else None
    return None


def _udp_datagram(packet):
    """``(destination port, payload)`` of an unfragmented IPv4/IPv6 UDP packet, else None."""
    if not packet:
        return None
    version = packet[0] >> 4
    if version == 4 and len(packet) >= 20:
        header = (packet[0] & 0x0F) * 4
        flags_fragment = struct.unpack('>H', packet[6:8])[0]
        if packet[9] != 17 or flags_fragment & 0x3FFF:        # not UDP, or a fragment
            return None
        udp = packet[header:]
    elif version == 6 and len(packet) >= 40:
        if packet[6] != 17:                                  # extension headers not read
            return None
        udp = packet[40:]
    else:
        return None
    if len(udp) < 8:
        return None
    port, length = struct.unpack('>2xHH', udp[:6])
    if length < 8 or length > len(udp):
        return None
    return port, bytes(udp[8:length])


def read_pcap(path, port=None):
    """The UDP payloads of a classic pcap capture (``tcpdump -w``), in capture order.

    Parameters
    ----------
    path : path
        A pcap file (micro- or nanosecond, either byte order) of link type
        :data:`PCAP_LINKTYPES` (``tcpdump -i lo`` writes Ethernet frames).
    port : int, optional
        Keep only datagrams to this UDP destination port.

    Returns
    -------
    list of (float, bytes)
        Time after the first kept datagram [s] and UDP payload. Non-UDP
        frames, IP fragments and other ports are skipped.

    Raises
    ------
    ValueError
        If the file cannot be read, is not a pcap, has another link type, is
        cut inside a record, or holds no matching datagram.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ValueError(f'{path}: cannot read the capture: {error}') from error
    if len(data) < 24 or data[:4] not in _PCAP_MAGIC:
        raise ValueError(f'{path}: not a pcap capture (pcapng is not read: '
                         'convert with editcap -F pcap)')
    order, resolution = _PCAP_MAGIC[data[:4]]
    linktype = struct.unpack(order + 'I', data[20:24])[0] & 0x0FFFFFFF
    if linktype not in PCAP_LINKTYPES:
        raise ValueError(f'{path}: link type {linktype} not read (have '
                         f'{", ".join(f"{k} {v}" for k, v in PCAP_LINKTYPES.items())})')
    datagrams, offset, first = [], 24, None
    while offset < len(data):
        if offset + 16 > len(data):
            raise ValueError(f'{path}: cut inside a record header at byte {offset}')
        seconds, fraction, included, _ = struct.unpack(order + '4I', data[offset:offset + 16])
        offset += 16
        if offset + included > len(data):
            raise ValueError(f'{path}: cut inside a record at byte {offset}')
        frame = data[offset:offset + included]
        offset += included
        packet = _ip_payload(linktype, frame, order)
        found = _udp_datagram(packet) if packet is not None else None
        if found is None or (port is not None and found[0] != port):
            continue
        stamp = seconds + fraction * resolution
        first = stamp if first is None else first
        datagrams.append((stamp - first, found[1]))
    if not datagrams:
        raise ValueError(f'{path}: no UDP datagram' + ('' if port is None else
                                                       f' to port {port}'))
    return datagrams


def _checksum(header):
    total = sum(struct.unpack(f'>{len(header) // 2}H', header))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF


def write_pcap(path, datagrams, port, source_port=50000):
    """Write ``(time [s], payload)`` datagrams as a raw-IP pcap, 127.0.0.1 to ``port``.

    The inverse of :func:`read_pcap` (microsecond stamps), e.g. to turn a
    scenario into a telemetry recording.
    """
    records = [struct.pack('<IHHiIII', 0xA1B2C3D4, 2, 4, 0, 0, 65535, LINKTYPE_RAW)]
    loopback = bytes([127, 0, 0, 1])
    for identifier, (stamp, payload) in enumerate(datagrams):
        udp = struct.pack('>HHHH', source_port, port, 8 + len(payload), 0) + bytes(payload)
        header = struct.pack('>BBHHHBBH4s4s', 0x45, 0, 20 + len(udp), identifier & 0xFFFF, 0,
                             64, 17, 0, loopback, loopback)
        header = header[:10] + struct.pack('>H', _checksum(header)) + header[12:]
        packet = header + udp
        microseconds = int(round(stamp * 1e6))
        records.append(struct.pack('<4I', microseconds // 1_000_000, microseconds % 1_000_000,
                                   len(packet), len(packet)) + packet)
    Path(path).write_bytes(b''.join(records))
