// A session's MJPEG stream: multipart/x-mixed-replace JPEG parts, which a plain
// <img src=".../mjpeg"> shows. One write at a time, at most two frames unsent; the client sends
// nothing after its request, so a read that completes means it went away.
#include <array>

#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>

#include "net.h"
#include "session_stream.h"

namespace fluoro::server::net {
namespace {

template <class Stream>
class MjpegConnection : public SessionStream,
                        public std::enable_shared_from_this<MjpegConnection<Stream>> {
 public:
  MjpegConnection(Stream&& stream, Server& server, std::shared_ptr<Session> session, Slot slot)
      : SessionStream(server, std::move(session), std::move(slot)),
        stream_(std::move(stream)),
        write_timer_(stream_.get_executor()) {}

  bool wants_message() const override { return false; }
  bool wants_jpeg() const override { return true; }

  void run(const std::string& request_id) {
    beast::get_lowest_layer(stream_).expires_never();
    bound_unsent(beast::get_lowest_layer(stream_).socket());
    head_ =
        "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=fluoroframe\r\n"
        "Cache-Control: no-cache, no-store\r\nX-Request-Id: " +
        request_id + "\r\nConnection: close\r\n\r\n";
    write_timer_.arm(beast::get_lowest_layer(stream_).socket());
    asio::async_write(stream_, asio::buffer(head_),
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        if (ec) return;
                        if (self->join(self) != Session::Join::ok)
                          return self->end("");  // ended, or full
                        self->watch();
                      });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(stream_.get_executor(),
               [self = this->shared_from_this(), f = std::move(f)]() mutable {
                 if (!self->open_ || f->jpeg.empty()) return;
                 self->keep(std::move(f));
                 if (!self->writing_) self->write_next();
               });
  }
  Path path() override {
    return net::path(beast::get_lowest_layer(stream_).socket().native_handle());
  }
  void event(std::string) override {}
  void end(std::string) override {
    asio::post(stream_.get_executor(), [self = this->shared_from_this()] {
      beast::error_code ec;
      beast::get_lowest_layer(self->stream_).socket().shutdown(tcp::socket::shutdown_both, ec);
      self->leave();
    });
  }

 private:
  // A read that completes only when the client goes away (it sends nothing after the request).
  void watch() {
    stream_.async_read_some(asio::buffer(sink_),
                            [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                              if (ec) return self->leave();
                              self->watch();
                            });
  }

  // The newest frame as one part, when one is waiting; the next goes once it is written.
  void write_next() {
    current_ = latest_.take();
    if (!current_) return;
    writing_ = true;
    part_ = "--fluoroframe\r\nContent-Type: image/jpeg\r\nContent-Length: " +
            std::to_string(current_->jpeg.size()) + "\r\n\r\n";
    static const std::string crlf = "\r\n";
    const std::array<asio::const_buffer, 3> bufs{asio::buffer(part_), asio::buffer(current_->jpeg),
                                                 asio::buffer(crlf)};
    write_timer_.arm(beast::get_lowest_layer(stream_).socket());
    asio::async_write(stream_, bufs,
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        self->writing_ = false;
                        if (!ec) self->sent(*self->current_, self->current_->jpeg.size());
                        self->current_.reset();
                        if (ec) return self->leave();
                        self->server_.metrics().frames_sent++;
                        self->write_next();
                      });
  }

  Stream stream_;
  WriteTimer write_timer_;
  std::string head_, part_;
  std::array<char, 256> sink_{};
  std::shared_ptr<const EncodedFrame> current_;  // the part being written
  bool writing_ = false;
};

}  // namespace

template <class Stream>
void serve_mjpeg(Stream stream, Server& server, std::shared_ptr<Session> session, Slot slot,
                 const std::string& request_id) {
  std::make_shared<MjpegConnection<Stream>>(std::move(stream), server, std::move(session),
                                            std::move(slot))
      ->run(request_id);
}

template void serve_mjpeg(beast::tcp_stream, Server&, std::shared_ptr<Session>, Slot,
                          const std::string&);
template void serve_mjpeg(TlsStream, Server&, std::shared_ptr<Session>, Slot, const std::string&);

}  // namespace fluoro::server::net
