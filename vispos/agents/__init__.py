"""Robots and camera agents that negotiate positioning over UDP (paper section 4, the Contract Net).

A ladder, each rung using only the ones below: ``wire`` (signed, versioned datagrams and their replay
windows), ``transport`` (requests with retransmission over asyncio UDP), ``directory`` (who offers which
positioning service, with leases), ``contract_net`` (call for proposals, bids, award, result or reported
failure), and the roles: the operator agent (``operator``, the directory service), one perception agent
per overhead camera (``perception``), the robot agent (``robot``: manager of its own positioning and
contractor for cooperative positioning). Beside them: ``schema`` (message bodies), ``world`` (the
simulated robots' true poses the agents render), ``faults`` (seeded loss, duplication, reordering, delay,
bit flips), ``clock`` (the running loop's clock, virtual in tests), ``ping`` (a liveness probe), and
``experiments`` (the negotiation experiments of Figs. 9-10).
"""
