// scenekb::server sources live here.
