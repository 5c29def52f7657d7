"""The offline closed loop: simulator, estimators and controller in one process on the one PCC loop, its periods
streamed to a bag (`bag_sink`), runs into output directories (`runs`) and the status line (`progress`)."""
