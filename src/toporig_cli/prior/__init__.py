"""The correspondence prior: ICT FaceKit's expressions carried onto any head's own vertices
(landmark alignment, template warp, side- and normal-aware closest point; the App. A fit and
transfer for the classical baseline)."""
