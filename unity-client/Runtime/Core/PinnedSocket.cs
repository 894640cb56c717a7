// A WebSocket over TLS that trusts exactly one certificate: the one whose SHA-256
// fingerprint the rig's settings pin (the server's self-signed certificate, as its log and
// /healthz show it). ClientWebSocket cannot do this on Mono: it ignores both
// ClientWebSocketOptions.RemoteCertificateValidationCallback and ServicePointManager's
// callback, and refuses a self-signed certificate. So the TLS stream is our own SslStream,
// the HTTP upgrade is written here (RFC 6455, section 4), and the framing is the runtime's
// (WebSocket.CreateFromStream).

using System;
using System.IO;
using System.Net.Security;
using System.Net.Sockets;
using System.Net.WebSockets;
using System.Security.Cryptography;
using System.Security.Cryptography.X509Certificates;
using System.Text;
using System.Threading;
using System.Threading.Tasks;

namespace Vrgps.Core
{
    /// <summary>Why a pinned connection was refused, in words.</summary>
    public sealed class PinMismatchException : Exception
    {
        public PinMismatchException(string message) : base(message) { }
    }

    public static class PinnedSocket
    {
        /// <summary>SHA-256 of a certificate's DER bytes, "AB:CD:…" (openssl's format).</summary>
        public static string Fingerprint(byte[] der)
        {
            using (var sha = SHA256.Create())
            {
                var hash = sha.ComputeHash(der);
                var sb = new StringBuilder(hash.Length * 3);
                for (int i = 0; i < hash.Length; i++)
                {
                    if (i > 0) sb.Append(':');
                    sb.Append(hash[i].ToString("X2"));
                }
                return sb.ToString();
            }
        }

        /// <summary>A pin as given (any case, with or without colons) in openssl's format.</summary>
        public static string Normalise(string pin)
        {
            var hex = pin.Replace(":", "").Replace(" ", "").ToUpperInvariant();
            var sb = new StringBuilder();
            for (int i = 0; i < hex.Length; i += 2)
            {
                if (i > 0) sb.Append(':');
                sb.Append(hex, i, Math.Min(2, hex.Length - i));
            }
            return sb.ToString();
        }

        /// <summary>Connects to a wss:// <paramref name="url"/>, accepting only the certificate
        /// with fingerprint <paramref name="pin"/>, and upgrades with the rig's token.</summary>
        public static async Task<WebSocket> ConnectAsync(Uri url, string token, string pin, CancellationToken cancel)
        {
            if (url.Scheme != "wss") throw new ArgumentException("a pinned certificate needs a wss:// URL, not " + url);
            string wanted = Normalise(pin);
            string seen = null;
            var tcp = new TcpClient { NoDelay = true };
            try
            {
                using (cancel.Register(() => tcp.Close()))
                    await tcp.ConnectAsync(url.Host, url.Port).ConfigureAwait(false);
                var ssl = new SslStream(tcp.GetStream(), false, (sender, cert, chain, errors) =>
                {
                    if (cert == null) return false;
                    seen = Fingerprint(cert.GetRawCertData());
                    return seen == wanted;
                });
                try
                {
                    await ssl.AuthenticateAsClientAsync(url.Host).ConfigureAwait(false);
                }
                catch (Exception e) when (seen != null && seen != wanted)
                {
                    throw new PinMismatchException("the server's certificate " + seen + " is not the pinned " + wanted + " (" + e.GetType().Name + ")");
                }
                await Upgrade(ssl, url, token, cancel).ConfigureAwait(false);
                return WebSocket.CreateFromStream(ssl, false, null, TimeSpan.FromSeconds(30));
            }
            catch
            {
                tcp.Close();
                throw;
            }
        }

        static async Task Upgrade(Stream stream, Uri url, string token, CancellationToken cancel)
        {
            var nonce = new byte[16];
            using (var rng = RandomNumberGenerator.Create()) rng.GetBytes(nonce);
            string key = Convert.ToBase64String(nonce);
            string request =
                "GET " + url.PathAndQuery + " HTTP/1.1\r\n" +
                "Host: " + url.Host + ":" + url.Port + "\r\n" +
                "Upgrade: websocket\r\n" +
                "Connection: Upgrade\r\n" +
                "Sec-WebSocket-Key: " + key + "\r\n" +
                "Sec-WebSocket-Version: 13\r\n" +
                "Authorization: Bearer " + token + "\r\n\r\n";
            var bytes = Encoding.ASCII.GetBytes(request);
            await stream.WriteAsync(bytes, 0, bytes.Length, cancel).ConfigureAwait(false);
            // The response head, a byte at a time: nothing of the first frame is read past it.
            var head = new StringBuilder();
            var one = new byte[1];
            while (!head.ToString().EndsWith("\r\n\r\n", StringComparison.Ordinal))
            {
                if (head.Length > 16384) throw new WebSocketException("the server's upgrade response is over 16 KiB");
                int n = await stream.ReadAsync(one, 0, 1, cancel).ConfigureAwait(false);
                if (n == 0) throw new WebSocketException("the server closed the connection during the upgrade");
                head.Append((char)one[0]);
            }
            var lines = head.ToString().Split(new[] { "\r\n" }, StringSplitOptions.None);
            if (!lines[0].StartsWith("HTTP/1.1 101", StringComparison.Ordinal))
                throw new WebSocketException("the server refused the upgrade: " + lines[0]);
            string accept;
            using (var sha = SHA1.Create())
                accept = Convert.ToBase64String(sha.ComputeHash(Encoding.ASCII.GetBytes(key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11")));
            foreach (var line in lines)
            {
                int colon = line.IndexOf(':');
                if (colon > 0 && line.Substring(0, colon).Trim().Equals("Sec-WebSocket-Accept", StringComparison.OrdinalIgnoreCase))
                {
                    if (line.Substring(colon + 1).Trim() == accept) return;
                    throw new WebSocketException("the server's Sec-WebSocket-Accept does not answer our key");
                }
            }
            throw new WebSocketException("the server's upgrade has no Sec-WebSocket-Accept");
        }
    }
}
