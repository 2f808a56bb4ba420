// A session's MJPEG stream: multipart/x-mixed-replace JPEG parts, which a plain
// <img src=".../mjpeg"> shows. One write at a time, at most two frames unsent; the client sends
// nothing after its request, so a read that completes means it went away.
#include <array>

#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>

#include "net.h"

namespace fluoro::server::net {
namespace {

template <class Stream>
class MjpegConnection : public Subscriber,
                        public std::enable_shared_from_this<MjpegConnection<Stream>> {
 public:
  MjpegConnection(Stream&& stream, Server& server, std::shared_ptr<Session> session, Slot slot)
      : stream_(std::move(stream)),
        server_(server),
        session_(std::move(session)),
        slot_(std::move(slot)),
        write_timer_(stream_.get_executor()) {}

  bool wants_message() const override { return false; }
  bool wants_jpeg() const override { return true; }

  void run(const std::string& request_id) {
    beast::get_lowest_layer(stream_).expires_never();
    head_ =
        "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=fluoroframe\r\n"
        "Cache-Control: no-cache, no-store\r\nX-Request-Id: " +
        request_id + "\r\nConnection: close\r\n\r\n";
    write_timer_.arm(beast::get_lowest_layer(stream_).socket());
    asio::async_write(stream_, asio::buffer(head_),
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        if (ec) return;
                        self->open_ = true;
                        self->server_.count_connection(+1);
                        if (self->session_->subscribe(self) != Session::Join::ok)
                          return self->end("");  // ended, or full
                        self->watch();
                      });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(stream_.get_executor(), [self = this->shared_from_this(), f = std::move(f)] {
      if (!self->open_ || f->jpeg.empty()) return;
      if (f->number <= self->newest_) return self->session_->count_dropped();  // as on the WS
      self->newest_ = f->number;
      if (self->writing_) {
        if (self->pending_) self->session_->count_dropped();
        self->pending_ = f;
        return;
      }
      self->write(f);
    });
  }
  void event(std::string) override {}
  void end(std::string) override {
    asio::post(stream_.get_executor(), [self = this->shared_from_this()] {
      beast::error_code ec;
      beast::get_lowest_layer(self->stream_).socket().shutdown(tcp::socket::shutdown_both, ec);
      self->gone();
    });
  }

 private:
  // A read that completes only when the client goes away (it sends nothing after the request).
  void watch() {
    stream_.async_read_some(asio::buffer(sink_),
                            [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                              if (ec) return self->gone();
                              self->watch();
                            });
  }

  void write(std::shared_ptr<const EncodedFrame> f) {
    writing_ = true;
    current_ = std::move(f);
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
                        self->current_.reset();
                        if (ec) return self->gone();
                        self->server_.metrics().frames_sent++;
                        if (self->pending_) {
                          auto next = std::move(self->pending_);
                          self->pending_.reset();
                          self->write(std::move(next));
                        }
                      });
  }

  void gone() {
    if (!open_) return;
    open_ = false;
    session_->unsubscribe(this);
    server_.count_connection(-1);
    pending_.reset();
  }

  Stream stream_;
  Server& server_;
  std::shared_ptr<Session> session_;
  Slot slot_;
  WriteTimer write_timer_;
  std::string head_, part_;
  std::array<char, 256> sink_{};
  std::shared_ptr<const EncodedFrame> pending_, current_;
  std::uint64_t newest_ = 0;  // the newest frame number taken (strand)
  bool writing_ = false, open_ = false;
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
