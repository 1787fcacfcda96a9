"""Optional: regenerate the uplink table with ns-3 (PyPI ``ns3``, LTE as a 5G proxy).

``pip install '.[ns3]'`` brings the real ns-3 (GPL-2.0) with its LENA LTE/EPC
module; 5G-LENA (NR) is not on PyPI, so this is an **LTE proxy** of the paper's NR
uplink. Nothing in the core imports this module: its only output is a delay table
(CSV) that ``Uplink`` reads like the default one.

One run per N: an eNB with N UEs on a 150 m circle (Friis propagation, fixed
positions), EPC to a remote host, each UE sending one ``payload`` UDP datagram every
100 ms (start times staggered). One-way delays come from the SeqTsHeader timestamp
in a C++ trace sink. PRR is the share of sent datagrams received within the 100 ms
cycle. RLC-UM buffers are raised to 4 MiB (the 10 KiB default drops the ~12 IP
fragments of a 17 KB datagram) and the SRS periodicity to 80 (room for 32 UEs).
"""

from __future__ import annotations

import numpy as np

from conductor.core.errors import ConductorError
from conductor.network.delay_table import DelayTable

_SINK = r"""
#include "ns3/core-module.h"
#include "ns3/network-module.h"
#include "ns3/applications-module.h"
#include <vector>
namespace conductor_ns3 {
std::vector<double> delays_ms;
void OnRx(ns3::Ptr<const ns3::Packet> p, const ns3::Address&, const ns3::Address&) {
  ns3::SeqTsHeader h;
  ns3::Ptr<ns3::Packet> c = p->Copy();
  c->RemoveHeader(h);
  delays_ms.push_back((ns3::Simulator::Now() - h.GetTs()).GetSeconds() * 1e3);
}
void Connect(ns3::Ptr<ns3::Application> app) {
  app->TraceConnectWithoutContext("RxWithAddresses", ns3::MakeCallback(&OnRx));
}
void Reset() { delays_ms.clear(); }
}
"""


def _import_ns3():  # pragma: no cover - exercised only with the optional extra
    try:
        from ns import ns
    except ImportError as exc:
        raise ConductorError(
            "ns-3 calibration needs the optional extra: pip install '.[ns3]' (PyPI ns3)"
        ) from exc
    import cppyy

    if not hasattr(cppyy.gbl, "conductor_ns3"):
        cppyy.cppdef(_SINK)
    return ns, cppyy.gbl.conductor_ns3


def run_uplink(
    n: int, payload_bytes: int, bandwidth_rb: int, seconds: float, seed: int
) -> tuple[np.ndarray, int]:  # pragma: no cover - optional extra
    """One-way delays (ms) of every received datagram, and the number sent."""
    ns, sink = _import_ns3()
    sink.Reset()
    ns.RngSeedManager.SetSeed(seed)
    ns.RngSeedManager.SetRun(n)
    ns.Config.SetDefault("ns3::LteRlcUm::MaxTxBufferSize", ns.UintegerValue(4 * 1024 * 1024))
    ns.Config.SetDefault("ns3::LteEnbRrc::SrsPeriodicity", ns.UintegerValue(80))
    lte = ns.CreateObject[ns.LteHelper]()
    epc = ns.CreateObject[ns.PointToPointEpcHelper]()
    lte.SetEpcHelper(epc)
    lte.SetAttribute("PathlossModel", ns.StringValue("ns3::FriisPropagationLossModel"))
    lte.SetEnbDeviceAttribute("UlBandwidth", ns.UintegerValue(bandwidth_rb))
    lte.SetEnbDeviceAttribute("DlBandwidth", ns.UintegerValue(bandwidth_rb))
    pgw = epc.GetPgwNode()
    remote_nodes = ns.NodeContainer()
    remote_nodes.Create(1)
    remote = remote_nodes.Get(0)
    internet = ns.InternetStackHelper()
    internet.Install(remote_nodes)
    p2p = ns.PointToPointHelper()
    p2p.SetDeviceAttribute("DataRate", ns.DataRateValue(ns.DataRate("100Gb/s")))
    p2p.SetChannelAttribute("Delay", ns.TimeValue(ns.MilliSeconds(1)))
    devices = p2p.Install(pgw, remote)
    addresses = ns.Ipv4AddressHelper()
    addresses.SetBase(ns.Ipv4Address("1.0.0.0"), ns.Ipv4Mask("255.0.0.0"))
    ifaces = addresses.Assign(devices)
    remote_addr = ifaces.GetAddress(1)
    routing = ns.Ipv4StaticRoutingHelper()
    remote_routes = routing.GetStaticRouting(remote.GetObject[ns.Ipv4]())
    remote_routes.AddNetworkRouteTo(ns.Ipv4Address("7.0.0.0"), ns.Ipv4Mask("255.0.0.0"), 1)
    enbs = ns.NodeContainer()
    enbs.Create(1)
    ues = ns.NodeContainer()
    ues.Create(n)
    positions = ns.ListPositionAllocator()
    positions.Add(ns.Vector(0.0, 0.0, 10.0))
    for k in range(n):
        a = 2 * np.pi * k / n
        positions.Add(ns.Vector(150.0 * np.cos(a), 150.0 * np.sin(a), 1.5))
    mobility = ns.MobilityHelper()
    mobility.SetMobilityModel("ns3::ConstantPositionMobilityModel")
    mobility.SetPositionAllocator(positions)
    mobility.Install(enbs)
    mobility.Install(ues)
    enb_devs = lte.InstallEnbDevice(enbs)
    ue_devs = lte.InstallUeDevice(ues)
    internet.Install(ues)
    epc.AssignUeIpv4Address(ue_devs)
    for k in range(n):
        ue_routes = routing.GetStaticRouting(ues.Get(k).GetObject[ns.Ipv4]())
        ue_routes.SetDefaultRoute(epc.GetUeDefaultGatewayAddress(), 1)
    lte.Attach(ue_devs, enb_devs.Get(0))
    port = 9000
    server = ns.UdpServerHelper(port)
    server_apps = server.Install(remote)
    sink.Connect(server_apps.Get(0))
    server_apps.Start(ns.Seconds(0.1))
    interval = 0.1
    packets = int(seconds / interval)
    for k in range(n):
        client = ns.UdpClientHelper(remote_addr.ConvertTo(), port)
        client.SetAttribute("MaxPackets", ns.UintegerValue(packets))
        client.SetAttribute("Interval", ns.TimeValue(ns.Seconds(interval)))
        client.SetAttribute("PacketSize", ns.UintegerValue(payload_bytes))
        app = client.Install(ues.Get(k))
        app.Start(ns.Seconds(0.5 + interval * k / n))
    ns.Simulator.Stop(ns.Seconds(0.5 + seconds + 0.5))
    ns.Simulator.Run()
    delays = np.array(list(sink.delays_ms), dtype=float)
    ns.Simulator.Destroy()
    return delays, n * packets


def calibrate(
    n_values: tuple[int, ...],
    payload_bytes: float,
    bandwidth_rb: int = 50,
    seconds: float = 2.0,
    seed: int = 1,
    deadline_ms: float = 100.0,
) -> DelayTable:  # pragma: no cover - optional extra
    """An uplink table for ``n_values`` × one payload from ns-3 runs."""
    if any(n < 1 for n in n_values) or payload_bytes <= 0:
        raise ConductorError("calibration needs N >= 1 and a positive payload")
    means, p95s, prrs = [], [], []
    for n in n_values:
        delays, sent = run_uplink(int(n), int(payload_bytes), bandwidth_rb, seconds, seed)
        on_time = delays[delays <= deadline_ms]
        if on_time.size == 0:
            raise ConductorError(f"ns-3 delivered nothing within {deadline_ms} ms at N={n}")
        means.append(float(on_time.mean()))
        p95s.append(max(float(np.percentile(on_time, 95)), float(on_time.mean()) * 1.001))
        prrs.append(min(1.0, on_time.size / max(sent, 1)))
    return DelayTable(
        n=np.asarray(n_values, float),
        payload=np.asarray([payload_bytes], float),
        mean=np.asarray(means)[:, None],
        p95=np.asarray(p95s)[:, None],
        prr=np.asarray(prrs)[:, None],
        provenance=(
            f"ns-3 LTE proxy (PyPI ns3), {bandwidth_rb} RB, Friis, UEs on a 150 m circle, "
            f"{payload_bytes:g} B every 100 ms, {seconds:g} s per N, seed {seed}; "
            f"PRR = share received within {deadline_ms:g} ms"
        ),
        source="conductor network calibrate --backend ns3",
    )
