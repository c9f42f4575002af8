"""The robot's bus: DBC, codec, end-to-end protection, transports, device drivers.

Knows nothing of learning, of the controllers or of the simulator: it imports
nothing from the rest of the project (the rest imports it).
Modules are small and separate, as in python-can (nothing is imported here,
so ``import drivers.e2e`` stays cheap):

==================  ==========================================================================
``robot.dbc``       every frame any node sends (``cantools dump drivers/robot.dbc``)
``errors``          the exception tree: DriverError > Config/Encode/Decode/Transport/LifecycleError
``records``         what one LOCISS channel received (Reception, ChannelReport, NOTHING)
``messages``        typed records (dataclasses) and named values of every frame
``e2e``             CRC-8 + alive counter (AUTOSAR E2E profile 1), checker, window state machine
``secoc``           authenticated frames (AUTOSAR SecOC style): signer, gate, freshness store
``codec``           records <-> ``can.Message`` on cantools; Protocol (the loaded DBC) and Codec
``endpoint``        FrameSender (counters + protect) and FrameReceiver (check + decode) per node
``consumer``        FrameConsumer: the one handle() of every consumer; LifecycleConsumer
``transport``       ``open_bus("virtual:robot1")`` and friends; BusSupervisor (states, reconnect)
``lifecycle``       configure / activate / deactivate / cleanup / error / shutdown
``locis_can``       host-side LOCISS driver over any frame link
``framing``         COBS + CRC-16 packets for the UART
``locis_serial``    the LOCISS UART link (pyserial) and driver
``kinematics``      omni-wheel kinematics, saturation, encoder wrap, pose integration
``base``            host-side base driver: wheel commands, encoders -> pose, status
``node``            heartbeat, goal set/clear, SYNC, EMCY producers and consumers
``dispatch``        FrameRouter: one frame source -> the drivers that consume it
``busload``         bus load of one robot from the DBC's cycle times
``slcan_adapter``   an emulated slcan serial CAN adapter (pty or TCP) bridged to a python-can bus
==================  ==========================================================================

``PROTOCOL.md`` beside this file has the frame map and the conventions.
"""
