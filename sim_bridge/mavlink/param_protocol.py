"""The parameter protocol: PARAM_REQUEST_LIST (paced), PARAM_REQUEST_READ, PARAM_SET, each answered by PARAM_VALUE.

ArduPilot's GCS_Param.cpp: a list is queued and sent a few at a time; a set answers with the stored value in the
parameter's own type; nothing comes back for a name the table does not have. The table is `params.ParamTable`."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

PARAMS_PER_SERVICE = 5  # PARAM_VALUEs of a PARAM_REQUEST_LIST per service() call: GCS_Param.cpp queued_param_send's
#                        cap per call on a link without flow control


class ParamProtocol:
    """Answers a ground station's parameter messages from the vehicle's `params` table."""

    def _init_param_protocol(self) -> None:
        self._param_queue: int | None = None  # next index of a PARAM_REQUEST_LIST being answered

    @property
    def sending_params(self) -> bool:
        """A PARAM_REQUEST_LIST is being answered: the world serves this vehicle often (`service`) until done."""
        return self._param_queue is not None

    def service(self) -> None:
        """The next PARAMS_PER_SERVICE parameters of a PARAM_REQUEST_LIST in progress; called after every physics
        step and, while a lockstep tick stands, every lockstep.SERVICE_PERIOD_S (at 200 Hz 1000 a second; the real
        ArduCopter SITL sent its 1349 in 0.7 s over TCP)."""
        i = self._param_queue
        if i is None or self.rebooting:
            return
        end = min(i + PARAMS_PER_SERVICE, len(self.params))
        for k in range(i, end):
            self._send_param(k)
        self._param_queue = end if end < len(self.params) else None

    def _on_param_request_list(self, m) -> None:
        """GCS_Param.cpp handle_param_request_list: the table is queued and sent a few at a time (queued_param_send
        paces it by the link's bandwidth), not in one burst: a burst of thousands of datagrams overflows the
        receiver's socket buffer and the ground station must re-request each lost one. A new request restarts it."""
        self._param_queue = 0

    def _on_param_request_read(self, m) -> None:
        i = m.param_index
        if i < 0:
            i = self.params.index.get(_param_name(m.param_id), -1)
        if 0 <= i < len(self.params):
            self._send_param(i)
        else:
            self.stats["params_unknown"] += 1

    def _on_param_set(self, m) -> None:
        name = _param_name(m.param_id)
        e = self.params.set(name, m.param_value, m.param_type)
        if e is None:
            self.stats["params_unknown"] += 1
            return
        self.stats["params_set"] += 1
        if name.startswith(self.stream_prefix):
            self._refresh_intervals()
        if name == self.sysid_param and 1 <= e.value <= 255:  # ArduPilot answers as the new id at once
            self.sysid = int(e.value)
            self.mav.srcSystem = self.sysid
        self._send_param(self.params.index[name])

    def _send_param(self, i: int) -> None:
        e = self.params.entries[i]
        self._send(self.mav.param_value_encode(e.name.encode(), self.params.wire_value(e), e.mav_type,
                                               len(self.params), i))

    HANDLERS = {
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        mav.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
    }


def _param_name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]
